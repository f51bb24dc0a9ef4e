"""A real-time recorder for the lock tests: 2 episodes of 6 s; prints "<episode> <seconds>" as it goes."""

import sys
from pathlib import Path

from magvla_data.record.sim_recorder import SimRecordConfig, record_sim_session


def main() -> None:
    def progress(k: int, t_s: float, _total: float) -> None:
        print(f"{k} {t_s:.3f}", flush=True)

    cfg = SimRecordConfig(task="A", episodes=2, seed=0, realtime=True, max_duration_s=6.0, jpeg_quality=50)
    record_sim_session(Path(sys.argv[1]), cfg, on_progress=progress)
    print("done", flush=True)


if __name__ == "__main__":
    main()
