from pathlib import Path

import numpy as np
from rerun.experimental import RrdReader

from magvla_data.record.live_view import RerunLiveView
from magvla_data.rig.interfaces import CameraFrame


def test_live_view_streams_every_third_frame_compressed(tmp_path: Path) -> None:
    view = RerunLiveView(every=3, save=tmp_path / "live.rrd")
    for i in range(9):
        view.frame(CameraFrame(host_ns=i * 33_000_000, seq=i, image=np.full((96, 128, 3), i, np.uint8)))
    view.close()
    assert view.logged == 3
    assert "/microscope" in set(RrdReader(str(tmp_path / "live.rrd")).store().schema().entity_paths())
