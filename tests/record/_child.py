"""A recorder process for the kill test: prints the episode time it has handed to the writer, line by line."""

import sys
from pathlib import Path

from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session


def main() -> None:
    out, episodes = Path(sys.argv[1]), int(sys.argv[2])

    def progress(k: int, t_s: float, _total: float) -> None:
        print(f"{k} {t_s:.4f}", flush=True)

    record_sim_session(
        out,
        SimRecordConfig(task="A", episodes=episodes, seed=0, max_duration_s=6.0, jpeg_quality=50),
        on_progress=progress,
    )
    print("done", flush=True)


if __name__ == "__main__":
    main()
