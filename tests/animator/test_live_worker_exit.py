"""Issue 17, defect 7: the live worker ends cleanly at the end of a video.

Its control thread is still blocked reading stdin when the run ends; reading through
``sys.stdin.buffer`` made the interpreter's shutdown die with "Fatal Python error:
_enter_buffered_busy: could not acquire lock for <_io.BufferedReader name='<stdin>'>".
"""

import os

from animator.live.worker import ProcessPipeline
from tests.animator.test_live_pipeline import N_VIDEO, live_data  # noqa: F401 - fixture


def test_worker_exits_cleanly_at_the_end_of_a_video(live_data, capfd):
    pipe = ProcessPipeline(live_data["model"], model_path=os.path.join(live_data["folder"], "model.aam"),
                           detector={"max_roll_deg": 90}, placement_calibration=live_data["placement"])
    for _ in range(3):  # the race shows up within a few runs when it is there
        stats = pipe.run(live_data["video"])
        assert stats.frames_in == N_VIDEO
    err = capfd.readouterr().err
    assert "Fatal Python error" not in err and "_enter_buffered_busy" not in err, err[-2000:]
