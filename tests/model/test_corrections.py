"""Corrections: the takeover trigger, the scripted operator finishing a rollout, and the intervention episode it
records, labelled and built with the demonstrations."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from magvla_data.dataset.build import BuildConfig, build_dataset
from magvla_data.episodes import episode_rows
from magvla_data.labels import label_file
from magvla_data.record.corrections import CorrectionConfig, CorrectionRecorder, TakeoverTrigger
from magvla_data.record.curation import Curation
from magvla_data.record.reader import read_checked
from magvla_data.record.session import Session
from magvla_model.data import SplitData
from magvla_model.evaluate import policy_dir
from magvla_model.policy import MagVLAPolicy
from magvla_model.rollout import rollout, run_trial
from magvla_model.rollout_config import RolloutConfig

MEAN, STD = np.full(4, 10_000.0), np.full(4, 1_000.0)


def trigger(**overrides: float) -> TakeoverTrigger:
    cfg = CorrectionConfig(out=Path("unused"), **{"min_policy_s": 1.0, "stall_s": 2.0, **overrides})  # type: ignore[arg-type]
    return TakeoverTrigger(cfg, MEAN, STD)


def feed(trig: TakeoverTrigger, progress: list[float], phase: int = 0, state: np.ndarray = MEAN, clipped=False):
    """One update per 0.1 s step; the first hit as (step, trigger) or None."""
    for k, p in enumerate(progress):
        hit = trig.update(0.1 * k, phase, p, state, clipped)
        if hit is not None:
            return k, hit[0]
    return None


def test_a_stall_is_no_progress_for_stall_s_and_progress_restarts_the_clock() -> None:
    assert feed(trigger(), [0.0] * 40) == (20, "stall")  # 2 s without 100 um of progress
    assert feed(trigger(), [0.0] * 15 + [150.0] * 25) == (35, "stall")  # progress at 1.5 s: stalled at 3.5 s
    assert feed(trigger(), [10.0 * k for k in range(60)]) is None  # 100 um a second: always progressing
    assert feed(trigger(), [0.0] * 9) is None


def test_a_new_phase_measures_progress_from_its_start() -> None:
    trig = trigger()
    for k in range(15):
        assert trig.update(0.1 * k, 0, 0.0, MEAN, False) is None
    # engaged at 1.5 s: 1.9 s later still no stall (the approach's stalled time does not count)
    assert all(trig.update(1.5 + 0.1 * k, 1, 5000.0, MEAN, False) is None for k in range(20))
    hit = trig.update(3.5, 1, 5000.0, MEAN, False)
    assert hit is not None and hit[0] == "stall" and "cargo moved no further" in hit[1]


def test_out_of_distribution_and_clipped_runs_trigger_but_not_before_min_policy_s() -> None:
    far = MEAN + np.array([0.0, 0.0, 4.5 * 1000, 0.0])
    hit = trigger().update(1.0, 0, 0.0, far, False)
    assert hit is not None and hit[0] == "out_of_distribution" and "right x" in hit[1]
    assert trigger().update(0.9, 0, 0.0, far, False) is None  # the policy's first second is its own
    assert trigger().update(1.0, 0, 0.0, MEAN + 3.9 * 1000, False) is None
    progress = [20.0 * k for k in range(40)]  # progressing, so no stall
    assert feed(trigger(clipped_steps=10), progress, clipped=True) == (10, "clipped")
    trig, hits = trigger(clipped_steps=10), []
    for k in range(40):  # every 9th step unclipped: never 10 in a row
        hits.append(trig.update(0.1 * k, 0, 20.0 * k, MEAN, k % 9 != 8))
    assert hits == [None] * 40


@pytest.mark.parametrize(
    "field, value", [("stall_s", 0.0), ("progress_um", float("nan")), ("lead_in_s", -1.0), ("clipped_steps", 0)]
)
def test_correction_config_refuses_bad_values(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        CorrectionConfig(out=Path("x"), **{field: value})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown operator style"):
        CorrectionConfig(out=Path("x"), style="sleepy")


@pytest.fixture(scope="module")
def policy(tiny_run: Path) -> MagVLAPolicy:
    return MagVLAPolicy.from_pretrained(policy_dir(tiny_run))


def test_without_a_takeover_a_trial_is_the_plain_rollout(policy: MagVLAPolicy, tmp_path: Path) -> None:
    cfg = RolloutConfig(task="B", trials=1, max_duration_s=3.0)
    plain = run_trial(policy, cfg, seed=10_000)
    never = CorrectionConfig(out=tmp_path / "RAW2", min_policy_s=100.0)
    with CorrectionRecorder(never, "tiny", MEAN, STD) as rec:
        watched = run_trial(policy, cfg, seed=10_000, corrections=rec)
    assert watched.states_ticks == plain.states_ticks and watched.takeover_s is None  # same pixels, same actions
    assert Session.open(tmp_path / "RAW2").episodes == []  # nothing recorded without a takeover


@pytest.mark.slow
def test_a_takeover_is_recorded_labelled_and_built_into_train_only(
    policy: MagVLAPolicy, docs_raw: Path, docs_ds: Path, tmp_path: Path
) -> None:
    raw2 = tmp_path / "RAW2"
    cfg = CorrectionConfig(out=raw2, min_policy_s=1.5, stall_s=1.5, lead_in_s=1.0, operator_max_s=45.0)
    mean, std = np.asarray(policy.stats.state_mean), np.asarray(policy.stats.state_std)
    # layout 20004: the scripted operator alone delivers in 16 s (20000: 25 s), a shorter intervention to record
    with CorrectionRecorder(cfg, "tiny-run", mean, std) as rec:
        summary = rollout(policy, RolloutConfig(task="A", trials=1, first_seed=20_004), corrections=rec)
    trial = summary["results"][0]
    assert summary["takeovers"] == 1 and trial["takeover_s"] >= 1.5 and trial["trigger"] is not None
    assert trial["transport_success"] is False  # the policy did not finish it: the operator did
    assert trial["operator_success"] is True and trial["intervention_episode"] == 0
    json.dumps(summary)

    session = Session.open(raw2)
    (entry,) = session.episodes
    assert entry.status == "complete" and entry.seed == 20_004 and entry.operator.startswith("scripted:")
    episode = read_checked(session.path_of(entry), entry.frames, entry.status)
    meta = episode.meta
    assert meta["intervention"] is True and meta["takeover"]["trigger"] == trial["trigger"]
    assert meta["takeover"]["policy"] == "tiny-run" and meta["takeover"]["arms"] == ["left", "right"]
    at_s = meta["takeover"]["at_s"]
    assert 0.95 <= at_s <= 1.0  # the lead-in: 1 s of the policy's control before the takeover
    takeover_ns = meta["start_host_ns"] + round(at_s * 1e9)
    before = [f for f in episode.frames if f.host_ns < takeover_ns]
    assert 28 <= len(before) <= 30  # 30 Hz frames of the lead-in
    assert [e["kind"] for e in episode.topics["/events"]] == ["episode_start", "takeover", "episode_end"]
    haptics = episode.topics["/haptic/left"]
    assert haptics and min(h["host_ns"] for h in haptics) > takeover_ns  # the hands only after the takeover
    commands = episode.topics["/command/left"]
    assert any(c["host_ns"] < takeover_ns for c in commands)  # the policy's commands in the lead-in
    assert episode.topics["/sim/ground_truth"][-1]["phase"] == 1

    state = Curation.load(raw2).state(0)
    assert state.trim is not None and state.trim[0] == pytest.approx(at_s, abs=1e-3)  # the operator's part kept
    (row,) = episode_rows([raw2])
    assert row["intervention"] is True and row["trim"][0] == pytest.approx(at_s, abs=1e-3)

    label_file(session.path_of(entry), trim=state.trim)
    out = tmp_path / "DS2"
    result = build_dataset([docs_raw, raw2], out, BuildConfig(seed=0, include_timeout=True))  # docs_ds's + RAW2
    split = json.loads((out / "split.json").read_text())["episodes"]
    assert split["RAW2/episode_000000"]["split"] == "train" and split["RAW2/episode_000000"]["intervention"]
    before_split = json.loads((docs_ds / "split.json").read_text())["episodes"]
    assert {k: v["split"] for k, v in split.items() if k.startswith("RAW/")} == {
        k: v["split"] for k, v in before_split.items()
    }  # val and test are the demonstrations' as before
    assert result["interventions"] == {"train": 1, "val": 0, "test": 0}
    kept_s = entry.duration_s - at_s
    built = split["RAW2/episode_000000"]
    assert built["history_rows"] == 5  # the lead-in's last half second: the first samples' history, as it was
    assert built["frames"] - 5 == pytest.approx(10 * kept_s, abs=2)  # the samples: from the takeover on
    train = SplitData(out / "train", 56)
    rows = np.flatnonzero(train.episode == built["episode_index"])
    history = rows[~np.isin(rows, train.samples)]
    assert history.tolist() == rows[:5].tolist()
    times = pd.concat(pd.read_parquet(f) for f in sorted((out / "train" / "data").rglob("*.parquet")))
    capture = np.stack(times["capture_time_s"].to_numpy()).ravel()[rows]
    assert (capture[:5] < at_s).all() and capture[5] == pytest.approx(at_s, abs=0.04)  # before the takeover
    assert "Interventions: 1 episodes" in (out / "README.md").read_text()
