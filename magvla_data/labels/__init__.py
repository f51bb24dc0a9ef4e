"""Automatic approach (0) / transport (1) labels for every camera frame of a raw episode, from motion cues.

    microscope video ──► find the cargo (Hough circle in the first frame) ──► track it (normalised template
                         matching, sub-pixel) ──► cargo displacement d(t) in um
    arm states       ──► speeds of both manipulators and of the magnet pair's separation ──► "arms driving"

The phase switches when the robot has engaged the cargo and the cargo moves with it: the first time d(t) passes
``move_um`` AND keeps growing by ``sustain_um`` within ``sustain_s`` (a bump during the approach does not count),
but no earlier than ``hold_s`` after the cargo's motion began (``onset_um``). The arm states check the result:
the arms must be driving in the second after the switch, the cargo must follow them in the ``push_check_s``
after it (still while they drive: the motion was not the robot's push), the motion must not have begun long
before the switch (a cargo that stuck or crept), and the track must be good up to the frame that confirmed the
switch (where the labels depend on it), else the episode's confidence drops and it is listed for review.
Phases are monotonic: approach, then transport.

Labels live next to the recording, never inside it: ``episode_NNNNNN.labels.json`` (written atomically).
A manual override ``episode_NNNNNN.labels.override.json`` takes precedence over the automatic labels::

    {"ranges": [[0, 311, 0], [312, -1, 1]]}      # [first_frame, last_frame (inclusive, -1 = end), phase]

The package by concern: ``tracking.py`` (the video cue), ``labeller.py`` (the rule, the arm cue, ``label_file``),
``sidecar.py`` (where labels live, overrides, checked reading), ``sessions.py`` (whole sessions: which episodes,
the summary).
"""

from magvla_data.labels.labeller import LabelerConfig, arm_speeds, ground_truth_phase, label_episode, label_file
from magvla_data.labels.sidecar import (
    LABELS_VERSION,
    EpisodeLabels,
    apply_override,
    override_path,
    read_sidecar,
    sidecar_path,
    span_of,
    write_sidecar,
)
from magvla_data.labels.tracking import track_cargo

__all__ = [
    "LABELS_VERSION",
    "EpisodeLabels",
    "LabelerConfig",
    "apply_override",
    "arm_speeds",
    "ground_truth_phase",
    "label_episode",
    "label_file",
    "override_path",
    "read_sidecar",
    "sidecar_path",
    "span_of",
    "track_cargo",
    "write_sidecar",
]
