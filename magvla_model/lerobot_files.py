"""What makes a saved Mag-VLA policy folder a LeRobot policy folder too (``lerobot_policy_magvla``): the
``"type": "magvla"`` in config.json (``MagVLAPolicy.save`` writes it) and LeRobot's processor files, written here
with LeRobot's public processor API.

Mag-VLA's preprocessing (the loader's resize, the history, the frame-feature cache) is its ``PolicyController``'s,
so the pipelines only rename (LeRobot's ``--rename_map``) and move tensors between devices.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

LEROBOT_TYPE = "magvla"  # the policy type config.json carries (--policy.type)


def processors(device: str = "cpu") -> tuple[Any, Any]:
    """(preprocessor, postprocessor) pipelines: rename, batch dimension and device in; cpu out."""
    from lerobot.processor import (
        AddBatchDimensionProcessorStep,
        DeviceProcessorStep,
        RenameObservationsProcessorStep,
        make_policy_processor_pipelines,
    )

    return make_policy_processor_pipelines(
        input_steps=[
            RenameObservationsProcessorStep(rename_map={}),
            AddBatchDimensionProcessorStep(),
            DeviceProcessorStep(device=device),
        ],
        output_steps=[DeviceProcessorStep(device="cpu")],
    )


def write_processors(directory: Path) -> None:
    """LeRobot's policy_preprocessor.json and policy_postprocessor.json in ``directory``."""
    pre, post = processors()
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
