"""A child Python process that runs the batch fits beside the frames (FitProcess).

Kept free of numpy and the segmenters so that a program can start the child first thing
(prestart), and the child's imports overlap with its own instead of delaying the first frames.
"""
import collections
import os
import pickle
import subprocess
import sys
import threading
from concurrent.futures import Future

_prestarted = []
# Niceness of a fit child: the fits are background work, so when the cores are short the
# frames' own work (tracking, labelling, posing) goes first and a fit lands a few frames later.
FIT_NICENESS = 10


class FitProcess:
    """A child Python process running picklable jobs sent over a pipe; submit() returns a Future.

    Not multiprocessing: its spawn re-imports the parent's main script, and fork is unsafe
    beside DDS threads. The child exits when its stdin closes, so also when the parent dies.
    """

    @classmethod
    def prestart(cls, niceness=FIT_NICENESS, prestart_fits=False):
        """Start one child of this niceness now, for the next user that wants one to take."""
        if not any(proc.niceness == niceness for proc in _prestarted):
            _prestarted.append(cls(niceness, prestart_fits))

    @classmethod
    def take_prestarted(cls, niceness=FIT_NICENESS):
        """The prestarted child of this niceness, if any and still alive (then no longer on offer)."""
        for proc in [p for p in _prestarted if p.niceness == niceness]:
            _prestarted.remove(proc)
            if proc._proc.poll() is None:
                return proc
        return None

    def __init__(self, niceness=FIT_NICENESS, prestart_fits=False):
        """niceness: the child's; prestart_fits: the child prestarts a fit child of its own
        first thing (a child that will run an OnlineSegmenter), before its own imports."""
        self.niceness = int(niceness)
        # One BLAS thread in the child: the other cores serve the frames.
        env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1',
                   MS_ROS_CHILD_NICENESS=str(self.niceness))
        env.pop('MS_ROS_PRESTART_FITS', None)
        if prestart_fits:
            env['MS_ROS_PRESTART_FITS'] = '1'
        self._proc = subprocess.Popen(
            [sys.executable, '-c', 'from ms_ros.core.fit_process import serve_fits; serve_fits()'],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self._lock = threading.Lock()
        self._futures = collections.deque()
        self._reader = threading.Thread(target=self._read, name='ms_ros_fit_reader', daemon=True)
        self._reader.start()

    @property
    def alive(self):
        return self._proc.poll() is None

    def submit(self, fn, *args):
        future = Future()
        with self._lock:
            try:
                pickle.dump((fn, args), self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                self._proc.stdin.flush()
            except (OSError, ValueError) as exc:
                future.set_exception(RuntimeError(f'fit process gone: {exc}'))
                return future
            self._futures.append(future)
        return future

    def _read(self):
        while True:
            try:
                result = pickle.load(self._proc.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                break
            with self._lock:
                future = self._futures.popleft() if self._futures else None
            if future is not None:
                future.set_result(result)
        with self._lock:
            while self._futures:
                self._futures.popleft().set_exception(RuntimeError('fit process exited'))

    def shutdown(self, wait=True, cancel_futures=True):
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5.0 if wait else 0.5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(timeout=1.0)


def serve_fits():
    """Child side of FitProcess: unpickle (fn, args), run, pickle the result back, until EOF."""
    import signal
    # Ctrl-C reaches the whole process group: the parent decides, and closes our stdin.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    niceness = int(os.environ.get('MS_ROS_CHILD_NICENESS', FIT_NICENESS))
    if niceness:
        os.nice(niceness)
    if os.environ.pop('MS_ROS_PRESTART_FITS', None):
        FitProcess.prestart()        # its imports overlap with ours
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr          # a stray print must not corrupt the result pipe
    # Import the fitting code (and the default method) while the parent is still starting up;
    # OnlineSegmenter.warm_up then primes the method it uses with a tiny fit.
    import ms_ros.core.online  # noqa: F401
    from ms_ros.core.registry import segmenter_class
    segmenter_class('sim')
    while True:
        try:
            fn, args = pickle.load(stdin)
        except (EOFError, OSError):
            # Every result is flushed: skip the interpreter's teardown of numpy and scipy,
            # which the parent's shutdown() would otherwise wait for (about 0.15 s).
            os._exit(0)
        try:
            result = fn(*args)
        except Exception as exc:     # reported to the parent as a failed fit, never a dead child
            result = RuntimeError(f'{type(exc).__name__}: {exc}')
        try:
            pickle.dump(result, stdout, protocol=pickle.HIGHEST_PROTOCOL)
            stdout.flush()
        except (BrokenPipeError, OSError):
            os._exit(0)              # the parent is gone (shut down mid-frame): nobody to answer
