# The whole rig from the simulator: rehearse recording, rollouts and corrections before the real rig is switched on
# (docs/hardware.md, "Rehearsing"). Every command runs its hardware code path over these devices.
# Replace any `simulated` with the real device's section (docs/examples/rig.yaml) to mix real and simulated parts:
# real Touch devices over simulated manipulators and camera let an operator practise with their own hands.
um_per_tick: 1.0
control_hz: 120
simulator:
  task: A        # the phantom: A, B or C
  seed: 0        # the first layout; each scene after a finished episode takes the next
manipulators:
  left: simulated
  right: simulated
haptics:         # simulated: the scripted operator holds the styluses and presses the episode button
  left: simulated
  right: simulated
camera: simulated
episode_button: 2
