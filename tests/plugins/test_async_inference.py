"""LeRobot's async inference with Mag-VLA: ``magvla-policy-server`` (LeRobot's PolicyServer, lerobot_compat) serves
the policy's own chunks, every observation joins its history, and LeRobot's RobotClient drives magvla_sim with it
on loopback (benchmarks/async_inference.py at toy size, configured by docs/lerobot.md's commands)."""

from __future__ import annotations

import pickle
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from magvla_model.evaluate import policy_dir

ROOT = Path(__file__).resolve().parents[2]
pytest.importorskip("grpc")  # lerobot[async]: the policy plugin's dependency


class _Peer:
    def peer(self) -> str:
        return "ipv4:127.0.0.1:1"


def _observation(rng: np.random.Generator, state: np.ndarray, step: int):  # noqa: ANN202
    from lerobot.async_inference.helpers import TimedObservation

    from magvla_data.contract import ROBOT_STATE_NAMES

    frame = rng.integers(0, 256, size=(96, 128, 3), dtype=np.uint8)
    raw = {**{n: float(v) for n, v in zip(ROBOT_STATE_NAMES, state, strict=True)}, "microscope": frame}
    raw["task"] = "push the cargo into the goal"
    return TimedObservation(timestamp=time.time(), observation=raw, timestep=step)


def test_the_server_serves_the_policys_own_chunks_with_every_observation_in_its_history(
    tiny_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Observations the server filters out (a timestep it already predicted, a state within 1 tick of the last)
    still join Mag-VLA's history, so the chunk it serves is the one the policy in this process gives after the
    same observations."""
    monkeypatch.chdir(tmp_path)  # LeRobot's server module writes logs/ where it is imported
    from lerobot.async_inference.helpers import RemotePolicyConfig, raw_observation_to_observation
    from lerobot.transport import services_pb2
    from lerobot.utils.feature_utils import hw_to_dataset_features
    from lerobot_policy_magvla import MagvlaPolicy
    from lerobot_policy_magvla.server import MagvlaPolicyServerConfig
    from lerobot_robot_magvla.robots import _features as robot_features

    from magvla_data.dataset.lerobot_compat import magvla_policy_server

    path = policy_dir(tiny_run)
    server = magvla_policy_server()(MagvlaPolicyServerConfig(host="127.0.0.1", port=1, fps=10))
    assert server.config.jpeg_quality == 85  # the recorders' quality, by default
    observed, _ = robot_features(96, 128, "delta")  # magvla_sim's, at a small frame size
    features = hw_to_dataset_features(observed, "observation", use_video=False)  # as LeRobot's client sends them
    setup = RemotePolicyConfig("magvla", str(path), features, 5, "cpu")
    server.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(setup)), _Peer())
    assert server.policy.config.image_features  # the robot's microscope, filled in (a saved policy names none)

    rng = np.random.default_rng(0)
    state = np.array([100.0, 200.0, 300.0, 400.0])
    first = _observation(rng, state, step=0)
    assert server._enqueue_observation(first)
    server._predict_action_chunk(server.observation_queue.get_nowait())
    filtered = [_observation(rng, state + 0.2, step=1) for _ in range(3)]  # within 1 tick of the last: filtered
    assert [server._enqueue_observation(o) for o in filtered] == [False, False, False]
    controller = server.policy._rows[0][0]
    assert controller.t == 4  # all four joined the history
    last = _observation(rng, state + 40.0, step=2)
    assert server._enqueue_observation(last)
    served = server._predict_action_chunk(server.observation_queue.get_nowait())
    assert [a.get_timestep() for a in served] == [2, 3, 4, 5, 6]

    reference = MagvlaPolicy.from_pretrained(path)  # the same observations in this process, the same inferences
    reference.config.jpeg_quality = 85
    images = {"observation.images.microscope": server.policy_image_features["observation.images.microscope"]}

    def batch(obs):  # noqa: ANN001, ANN202
        out = raw_observation_to_observation(obs.get_observation(), features, images)
        return {**out, "task": [out["task"]]}

    reference.predict_action_chunk(batch(first))
    for obs in filtered:
        reference.observe(batch(obs))
    expected = reference.predict_action_chunk(batch(last))[0]
    np.testing.assert_allclose(torch.stack([a.get_action() for a in served]).numpy(), expected.numpy(), atol=1e-5)


def test_a_bad_server_option_is_one_line_and_exit_2(monkeypatch: pytest.MonkeyPatch, capsys) -> None:  # noqa: ANN001
    from lerobot_policy_magvla import server

    monkeypatch.setattr(sys, "argv", ["magvla-policy-server", "--port=8080", "--jpeg_quality=101"])
    with pytest.raises(SystemExit) as exit_:
        server.main()
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["magvla-policy-server: --jpeg_quality must be in 0..100 (0: frames as sent), got 101"]


def test_the_documented_commands_are_the_benchmarks() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import async_inference as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    text = (ROOT / "docs" / "lerobot.md").read_text()
    server_line = next(ln for ln in text.splitlines() if ln.startswith(".venv/bin/magvla-policy-server "))
    assert shlex.split(server_line)[1:] == bench.documented_server_args(8080, 10)
    client_line = next(ln for ln in text.splitlines() if bench.CLIENT_MODULE in ln and ln.startswith(".venv"))
    documented = shlex.split(client_line)[3:]
    assert documented == bench.documented_client_args(Path("RUN/policy"), 8080, 10, "B")


@pytest.mark.slow
def test_lerobots_robot_client_drives_magvla_sim_from_the_policy_server(tiny_run: Path) -> None:
    """The benchmark at toy size: the server a process of its own on loopback, LeRobot's RobotClient with the
    documented options, 3 s of control each way (the benchmark runs in this process, as test_benchmarks runs the
    others, which has imported LeRobot's client already)."""
    from tests.test_benchmarks import _script

    result = _script("async_inference.py", "--policy", str(policy_dir(tiny_run)), "--duration", "3")
    for way in ("async", "sync"):  # the rates themselves are the benchmark's figures (a loaded CI: lower)
        assert result[way]["actions"] >= 5 and 0 < result[way]["control_hz"] <= 11, result
    assert result["async"]["chunks"] >= 5 and result["async"]["chunk_latency"]["p50_ms"] > 0, result
    assert result["async_latency_over_sync"] > 0
