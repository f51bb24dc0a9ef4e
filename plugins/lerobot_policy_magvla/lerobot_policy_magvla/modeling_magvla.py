"""``MagvlaPolicy``: LeRobot's ``PreTrainedPolicy`` over magvla's own policy, controller and executor.

    LeRobot batch: observation.images.microscope (B, 3, H, W) in [0, 1], observation.state (B, 4) ticks, task
        ──► per batch row: PolicyController.observe(frame (H, W, 3) uint8, state)   (the loader's resize, history)
        ──► ChunkExecutor wants a chunk? PolicyController.infer() ──► ChunkExecutor.add(step, chunk)
        ──► ChunkExecutor.action(step): (B, 4) ticks, the delta for this step
        ──► --policy.action=position: + observation.state, the target for this step (a chunk: its running sum)

As ``magvla rollout --backend sim`` runs it with no simulated latency: the env applies the limits.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from lerobot_policy_magvla.configuration_magvla import MagvlaConfig
from magvla_data.contract import IMAGE_KEY, STATE_KEY, RobotAction
from magvla_model.policy import MagVLAPolicy
from magvla_model.rollout_config import Execution
from magvla_model.runtime import ChunkExecutor, PolicyController


class MagvlaPolicy(PreTrainedPolicy):
    """A saved Mag-VLA policy behind LeRobot's ``select_action`` / ``predict_action_chunk`` / ``reset``."""

    config_class = MagvlaConfig
    name = "magvla"

    def __init__(self, config: MagvlaConfig, model: MagVLAPolicy | None = None, **_: Any) -> None:
        super().__init__(config)
        if model is None:
            raise ValueError("MagvlaPolicy loads a saved Mag-VLA policy: --policy.path=RUN/policy")
        self.model = model.eval()
        self._rows: list[tuple[PolicyController, ChunkExecutor]] = []
        self._states = np.zeros((0, 4))  # (B, 4) ticks: each row's latest observed state
        self._step = 0

    @classmethod
    def from_pretrained(  # type: ignore[override]
        cls, pretrained_name_or_path: str | Path, *, config: MagvlaConfig | None = None, **kwargs: Any
    ) -> MagvlaPolicy:
        """The policy ``magvla train`` saved in ``pretrained_name_or_path`` (``MagVLAPolicy.from_pretrained``)."""
        path = Path(pretrained_name_or_path)
        if config is None:
            config = MagvlaConfig.from_pretrained(path)  # type: ignore[assignment]
        return cls(config, model=MagVLAPolicy.from_pretrained(path))  # type: ignore[arg-type]

    def reset(self) -> None:
        """A new episode: fresh histories, caches and executors."""
        self._rows, self._states, self._step = [], np.zeros((0, 4)), 0

    def get_optim_params(self) -> dict:
        raise NotImplementedError("Mag-VLA trains with magvla train (docs/training.md), not lerobot-train")

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict | None]:
        raise NotImplementedError("Mag-VLA trains with magvla train (docs/training.md), not lerobot-train")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Each row's chunk (B, K, 4) ticks from this observation (which joins the histories)."""
        self.observe(batch)
        return self.infer_chunk()

    @torch.no_grad()
    def infer_chunk(self) -> Tensor:
        """Each row's chunk (B, K, 4) ticks from the histories as they are (``observe`` fed them): deltas, or with
        ``action=position`` the targets they lead to from the latest observed state."""
        if not self._rows:
            raise RuntimeError("no observation yet: observe() a control step's batch first")
        chunks = np.stack([c.infer() for c, _ in self._rows])  # (B, K, 4) deltas
        if self.config.action == RobotAction.POSITION:  # type: ignore[attr-defined]
            chunks = self._states[:, None, :] + np.cumsum(chunks, axis=1)
        return torch.as_tensor(chunks, dtype=torch.float32)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """This step's action (B, 4) ticks: the executor's over the chunks so far, a new chunk when it wants one (the
        delta; with ``action=position`` the observed state plus it)."""
        self.observe(batch)
        actions = []
        for controller, executor in self._rows:
            if executor.wants_inference(self._step, 0):
                executor.add(self._step, controller.infer())
            action = executor.action(self._step)
            actions.append(np.zeros(4) if action is None else action)
        self._step += 1
        deltas = np.stack(actions)
        if self.config.action == RobotAction.POSITION:  # type: ignore[attr-defined]
            return torch.as_tensor(self._states + deltas, dtype=torch.float32)
        return torch.as_tensor(deltas, dtype=torch.float32)

    def observe(self, batch: dict[str, Tensor]) -> None:
        """A control step's observation joins each row's history (every step, whether or not a chunk is inferred at
        it: the history stays at the dataset's 10 Hz). LeRobot's async-inference server calls it for every
        observation its client sends (``magvla-policy-server``), then ``infer_chunk`` for the ones it runs."""
        frames = _frames_rgb(batch[IMAGE_KEY])  # (B, H, W, 3) uint8
        states = batch[STATE_KEY].detach().float().cpu().numpy()  # (B, 4) ticks
        if not self._rows:
            cfg: MagvlaConfig = self.config  # type: ignore[assignment]
            tasks = batch.get("task") or [""] * len(frames)
            tasks = [tasks] if isinstance(tasks, str) else tasks  # one observation's, unbatched
            self._rows = [
                (
                    PolicyController(self.model, str(task), seed=cfg.seed, jpeg_quality=cfg.jpeg_quality or None),
                    ChunkExecutor(Execution(cfg.execution), cfg.decay),
                )
                for task in tasks
            ]
        if len(self._rows) != len(frames):
            raise ValueError(f"the batch changed size inside an episode ({len(self._rows)} -> {len(frames)} rows)")
        for (controller, _), frame, state in zip(self._rows, frames, states, strict=True):
            controller.observe(frame, state)
        self._states = states.astype(float)


def _frames_rgb(images: Tensor) -> np.ndarray:
    """LeRobot's (B, 3, H, W) float frames in [0, 1] back to the (B, H, W, 3) uint8 frames they came from."""
    pixels = images.detach().float().cpu().clamp(0, 1).mul(255).round().to(torch.uint8)
    return pixels.permute(0, 2, 3, 1).contiguous().numpy()
