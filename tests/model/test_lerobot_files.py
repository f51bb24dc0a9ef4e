"""magvla_model/lerobot_files.py: the processor files that make a saved policy folder a LeRobot one too."""

from pathlib import Path

import torch

from magvla_data.contract import IMAGE_KEY, STATE_KEY
from magvla_model.lerobot_files import processors, write_processors


def test_the_processors_load_with_lerobot_evals_overrides_and_pass_magvlas_inputs_through(tmp_path: Path) -> None:
    from lerobot.processor import PolicyProcessorPipeline

    write_processors(tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == {"policy_preprocessor.json", "policy_postprocessor.json"}
    overrides = {"device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}}
    pre = PolicyProcessorPipeline.from_pretrained(
        tmp_path, config_filename="policy_preprocessor.json", overrides=overrides
    )
    image, state = torch.rand(3, 8, 8), torch.tensor([1.0, 2.0, 3.0, 4.0])
    out = pre({IMAGE_KEY: image, STATE_KEY: state, "task": "push the cargo"})
    assert torch.equal(out[IMAGE_KEY][0], image) and torch.equal(out[STATE_KEY][0], state)  # a batch of one
    assert out["task"] in ("push the cargo", ["push the cargo"])  # the prompt reaches the policy
    _, post = processors()
    action = torch.tensor([[0.5, -0.5, 1.0, 0.0]])
    assert torch.equal(post(action), action)  # nothing unnormalised: Mag-VLA predicts ticks
