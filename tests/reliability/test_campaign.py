"""The fault campaign (campaign.py, anywhere.py) in CI: every case clean, at least 180 of them, over every command
and every class of fault (crafted files, paths outside, two writers, kills, malformed content, manifest fields)."""

from pathlib import Path

import pytest

from tests.reliability.campaign import cases, report, run_case, run_in_process

COMMANDS = {"record", "recover", "label-phases", "build-dataset", "inspect", "train", "evaluate", "replay"}
COMMANDS |= {"rollout", "sim", "demo", "rig", "export"}


def test_the_campaign_covers_every_command_with_180_distinct_cases(tmp_path: Path) -> None:
    all_cases = cases()
    assert len(all_cases) >= 180 and len({c.name for c in all_cases}) == len(all_cases)
    probe = tmp_path
    from tests.reliability.campaign import Fixtures

    used = {c.argv(probe, Fixtures(probe, probe, probe))[0] for c in all_cases}
    assert used >= COMMANDS


CHUNKS = 4  # the cases in four tests, so that two workers share them (one fixture set for all, made once)


@pytest.fixture(scope="session")
def campaign_fixtures(docs_raw: Path, docs_ds: Path, tiny_run: Path):
    """The suite's shared session, dataset and run (``make_fixtures`` makes the same kinds when run alone): the
    campaign checks that no case changes them, so it also guards every other test that reads them."""
    from tests.reliability.campaign import Fixtures

    return Fixtures(docs_raw, docs_ds, tiny_run)


@pytest.mark.slow
@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_every_bad_input_and_fault_is_handled_cleanly(campaign_fixtures, tmp_path: Path, chunk: int) -> None:
    mine = cases()[chunk::CHUNKS]
    outcomes = [run_case(case, campaign_fixtures, tmp_path, run_in_process) for case in mine]
    summary = report(outcomes)
    print(summary)
    assert all(o.clean for o in outcomes), summary
