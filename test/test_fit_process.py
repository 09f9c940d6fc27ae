"""FitProcess: jobs run in a child process; a prestarted child is handed out once."""
import numpy as np

from ms_ros.core.fit_process import FitProcess


def test_prestarted_child_is_taken_once_and_runs_jobs():
    FitProcess.prestart()
    proc = FitProcess.take_prestarted()
    try:
        assert proc is not None and FitProcess.take_prestarted() is None
        assert proc.submit(np.add, 2, 3).result(timeout=60) == 5
        # A job that raises comes back as a failed fit, and the child keeps serving.
        failed = proc.submit(np.linalg.inv, np.zeros((2, 2))).result(timeout=60)
        assert isinstance(failed, RuntimeError) and 'LinAlgError' in str(failed)
        assert proc.submit(max, 4, 9).result(timeout=60) == 9
    finally:
        proc.shutdown()
