"""The names every layer shares: recorder, dataset builder, loader, runtime, metrics and the LeRobot plugins.

Define a literal of the contract here and import it; a test checks that no other module defines these names.
"""

from __future__ import annotations

ARMS = ("left", "right")
TASKS = ("A", "B", "C")
CAMERA_FPS = 30.0  # the microscope camera, Hz
DATASET_FPS = 10  # the training timeline, Hz
STALL_S = 0.5  # a gap longer than this in the camera's frames, or in every stream at once, is a stall
IMAGE_KEY = "observation.images.microscope"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
STATE_NAMES = ["x_left", "y_left", "x_right", "y_right"]  # ticks
ACTION_NAMES = ["dx_left", "dy_left", "dx_right", "dy_right"]  # ticks per step: next state - state
SPLIT_FILE = "split.json"  # a dataset's map of every source episode to its split (build-dataset writes it)
HISTORY_ONLY_KEY = "history_only"  # 1 on rows kept only as the history of the samples after them (before a trim)
