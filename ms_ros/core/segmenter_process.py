"""An OnlineSegmenter living in a child process (SegmenterProcess), driven frame by frame.

The per-frame work of the segmentation (labels, poses: 10-45 ms a frame with 300 features)
is Python-heavy. In a thread of the process that also tracks, plays and records, it shares one
GIL with them: on the image scenes both took about twice their own time, fell behind the
camera and dropped frames (occlusion seed 28 at real time: 62 of 78 label frames, image ->
labels p50 400 ms). In a child of its own it runs beside them on the other core. The child
is a FitProcess at normal priority (the fits, in its own FitProcess child, stay niced).

The proxy answers what the node asks of a segmenter between frames (dropped, window.fill,
segmenter_errors, confirming_first_model) from the state the child sends back with every
frame, so nothing waits on the child but process() itself.
"""
from types import SimpleNamespace

from ms_ros.core.fit_process import FitProcess
from ms_ros.core.window import DROP_KINDS

SEGMENTER_NICENESS = 0
# What the node reads of a segmenter between frames, sent back with every frame.
_STATE_KEYS = ('dropped', 'segmenter_errors', 'last_error', 'confirming_first_model', 'model_order')
_EMPTY_STATE = {'dropped': dict.fromkeys(DROP_KINDS, 0), 'fill': 0, 'segmenter_errors': 0,
                'last_error': None, 'confirming_first_model': False, 'model_order': None}

_segmenter = None          # the child's OnlineSegmenter (module state of the child process)


def prestart():
    """Start the child now (and its fit child), for the next SegmenterProcess to take."""
    FitProcess.prestart(SEGMENTER_NICENESS, prestart_fits=True)


def _state(seg):
    return dict({k: getattr(seg, k) for k in _STATE_KEYS}, fill=seg.window.fill)


def _create(kwargs):
    """Child side: a new OnlineSegmenter(**kwargs), its fit process starting; (constants, state)."""
    global _segmenter
    from ms_ros.core.online import OnlineSegmenter
    if _segmenter is not None:
        _segmenter.close()
    _segmenter = None
    seg = OnlineSegmenter(**kwargs)
    seg.warm_up()
    _segmenter = seg
    constants = {'F': seg.F, 'min_frames': seg.min_frames, 'first_model_fits': seg.first_model_fits,
                 'method': seg.method, 'camera_model': seg.camera_model}
    return constants, _state(seg)


def _process(ids, u, v, sigma, stamp, behind):
    """Child side: one frame; (FrameLabels or None, state)."""
    return _segmenter.process(ids, u, v, sigma, stamp, behind=behind), _state(_segmenter)


def _reset():
    _segmenter.reset()
    return _state(_segmenter)


def _warm_up_fits(timeout):
    """Child side: OnlineSegmenter.warm_up of the child's segmenter (starts its fit process)."""
    return _segmenter.warm_up(timeout=timeout)


class SegmenterProcess:
    """OnlineSegmenter(**kwargs) in a child process: process(), reset(), warm_up(), close(),
    its constants (F, min_frames, ...) and the state the node reads (_STATE_KEYS, window.fill)."""

    def __init__(self, **kwargs):
        self._kwargs = kwargs
        self._child = None
        self._start(timeout=0.0)

    def _start(self, timeout):
        self._child = (FitProcess.take_prestarted(SEGMENTER_NICENESS)
                       or FitProcess(SEGMENTER_NICENESS, prestart_fits=True))
        self._created = self._child.submit(_create, self._kwargs)
        self._constants = None
        self._apply_state(_EMPTY_STATE)
        if timeout:
            self.warm_up(timeout)

    def _apply_state(self, state):
        self._state = state
        self.window = SimpleNamespace(fill=state['fill'])

    def _wait_created(self, timeout=None):
        """The child's constants once OnlineSegmenter is built; raises what building raised."""
        if self._constants is None:
            outcome = self._created.result(timeout=timeout)
            if isinstance(outcome, Exception):
                raise ValueError(str(outcome).split(': ', 1)[-1])
            self._constants, state = outcome
            self._apply_state(state)
        return self._constants

    def check(self, timeout=60.0):
        """Wait until the child has built the segmenter; ValueError for bad parameters."""
        self._wait_created(timeout)
        return self

    def warm_up(self, timeout=0.0):
        """Whether the child (and its fit process) is ready, waiting up to timeout seconds."""
        try:
            self._wait_created(timeout or None)
        except TimeoutError:
            return False
        ready = self._child.submit(_warm_up_fits, timeout)
        try:
            return bool(ready.result(timeout=timeout + 1.0 if timeout else None))
        except TimeoutError:
            return False

    def __getattr__(self, name):
        # The state of the last frame (dropped, segmenter_errors, ...), else a constant of the
        # segmenter, once the child has it built. (Only names not found the usual way come here.)
        if name.startswith('_'):
            raise AttributeError(name)
        if name in _STATE_KEYS:
            return self._state[name]
        constants = self._wait_created()
        if name in constants:
            return constants[name]
        raise AttributeError(name)

    def process(self, ids, u, v, sigma=None, stamp=0, behind=False):
        """One frame through the child: FrameLabels or None, as OnlineSegmenter.process.

        A child that died is started again (window and object ids restart) and the frame
        raises RuntimeError, for the caller to report."""
        if not self._child.alive:
            self._restart('the segmenter process exited')
        self._wait_created()
        outcome = self._child.submit(_process, ids, u, v, sigma, stamp, behind).result()
        if isinstance(outcome, Exception):
            if not self._child.alive:
                self._restart(f'the segmenter process exited ({outcome})')
            raise outcome
        result, state = outcome
        self._apply_state(state)
        return result

    def _restart(self, why):
        self._child.shutdown(wait=False)
        self._start(timeout=30.0)
        raise RuntimeError(f'{why}; restarted it (window and object ids restart)')

    def reset(self):
        self._wait_created()
        self._apply_state(self._child.submit(_reset).result())

    def close(self):
        if self._child is not None:
            self._child.shutdown(wait=True)
            self._child = None
