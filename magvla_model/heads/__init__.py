"""Heads on the Mag-VLA memory: the motion-aware phase head and the four action heads of the ablation."""
