"""Timing hook for bench/replay_timing.py record: with MS_ROS_TIMING_LOG set, every process that
imports ms_ros.core.online logs to that file, per OnlineSegmenter.process call,
'P stamp behind frame', and per fit adopted, 'A frame started_frame' (OnlineSegmenter._frames).

Imported by Python at start-up from PYTHONPATH (site.py's sitecustomize), so it reaches the
segmenter's child process too; it patches the class once the module has been imported.
"""
import builtins
import os
import sys

if os.environ.get('MS_ROS_TIMING_LOG'):
    _fd = os.open(os.environ['MS_ROS_TIMING_LOG'], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    _import = builtins.__import__
    _patched = []

    def _write(line):
        os.write(_fd, f'{os.getpid()} {line}\n'.encode())

    def _patch(cls):
        process, adopt = cls.process, cls._adopt

        def logged_process(self, ids, u, v, sigma=None, stamp=0, behind=False):
            _write(f'P {int(stamp)} {int(bool(behind))} {self._frames + 1}')
            return process(self, ids, u, v, sigma, stamp, behind)

        def logged_adopt(self, outcome, meta):
            _write(f'A {self._frames} {meta[5]}')
            return adopt(self, outcome, meta)
        cls.process, cls._adopt = logged_process, logged_adopt

    def _hooked_import(name, *args, **kwargs):
        module = _import(name, *args, **kwargs)
        online = sys.modules.get('ms_ros.core.online')
        if not _patched and online is not None and hasattr(online, 'OnlineSegmenter'):
            _patched.append(True)
            _patch(online.OnlineSegmenter)
        return module
    builtins.__import__ = _hooked_import
