"""Helpers shared by the nodes: declared and validated parameters, QoS from parameters, diagnostics,
log-once problem counters and the bounded drop-oldest queue of image_pipeline's camera_calibration."""
import collections
import sys
import threading
import time
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions

from msg_conversions.diagnostics import make_array, make_status
from msg_conversions.stamps import make_header

QOS_CHOICES = ('reliable', 'best_effort', 'sensor_data')


@dataclass(frozen=True)
class Param:
    """One declared parameter: default (fixes the type), description, and what values it accepts."""

    name: str
    default: object
    description: str
    range: tuple = None        # (min, max) for int / float parameters
    choices: tuple = None      # allowed values for strings
    read_only: bool = False    # topics, QoS and threads are fixed at start
    check: object = None       # callable value -> reason string when bad, None when fine

    def descriptor(self):
        desc = ParameterDescriptor(name=self.name, description=self.description, read_only=self.read_only)
        if self.choices:
            desc.additional_constraints = 'one of: ' + ', '.join(map(str, self.choices))
        if self.range is not None:
            lo, hi = self.range
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            elif isinstance(self.default, float):
                desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        return desc

    def problem(self, value):
        """Why value is not acceptable, or None."""
        if self.range is not None and not isinstance(value, bool) and isinstance(value, (int, float)):
            lo, hi = self.range
            if not lo <= value <= hi:
                return f'{self.name}={value!r} is outside [{lo}, {hi}]'
        if self.choices and value not in self.choices:
            return f'{self.name}={value!r} is not one of {", ".join(map(str, self.choices))}'
        if self.check is not None:
            reason = self.check(value)
            if reason:
                return f'{self.name}={value!r}: {reason}'
        return None


def declare_parameters(node, specs):
    """Declare every Param with its descriptor; returns {name: value}; ValueError naming a bad start value."""
    values = {}
    for spec in specs:
        param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        values[spec.name] = param.value
        reason = spec.problem(param.value)
        if reason:
            raise ValueError(f'bad parameter: {reason}')
    return values


def add_validation(node, specs, on_change=None):
    """Refuse, with a reason, any runtime parameter set that a Param or on_change rejects.

    on_change(new_values: dict) -> reason or None is called with the proposed complete set of
    declared values; it may also apply them (it runs only once every single check passed).
    """
    by_name = {s.name: s for s in specs}

    def callback(params):
        proposed = {}
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            reason = spec.problem(p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            proposed[p.name] = p.value
        if on_change is not None and proposed:
            current = {name: node.get_parameter(name).value for name in by_name}
            current.update(proposed)
            reason = on_change(current)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
    return callback


def qos_profile(kind='reliable', depth=10):
    """QoSProfile from a parameter: 'reliable' | 'best_effort' | 'sensor_data', keep-last depth."""
    if kind == 'sensor_data':
        profile = QoSProfile(**{a: getattr(qos_profile_sensor_data, a)
                                for a in ('reliability', 'durability', 'history')}, depth=depth)
        return profile
    if kind not in QOS_CHOICES:
        raise ValueError(f'QoS {kind!r} is not one of {", ".join(QOS_CHOICES)}')
    reliability = ReliabilityPolicy.RELIABLE if kind == 'reliable' else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=reliability,
                      durability=DurabilityPolicy.VOLATILE)


def qos_overrides():
    """Standard `qos_overrides.<topic>.<entity>.<policy>` parameters on top of our defaults."""
    return QoSOverridingOptions.with_default_policies()


class ProblemLog:
    """Count problems by kind and log the first of each kind only (a bad stream must not flood the log)."""

    def __init__(self, logger):
        self._logger = logger
        self.counts = collections.Counter()

    def report(self, kind, message, n=1, level='warning', note='dropped'):
        first = self.counts[kind] == 0
        self.counts[kind] += n
        if first:
            getattr(self._logger, level)(
                f'{message} ({note}; further "{kind}" problems are only counted in /diagnostics)')


class DropOldestQueue:
    """Bounded FIFO that drops its oldest item when full, so a slow consumer works on recent data.

    As camera_calibration's BufferQueue: the producer (a subscription callback) never blocks.
    """

    def __init__(self, maxsize):
        self._items = collections.deque()
        self.maxsize = int(maxsize)
        self._cond = threading.Condition()
        self.dropped = 0
        self._closed = False

    def put(self, item):
        with self._cond:
            while len(self._items) >= self.maxsize:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def get(self, timeout=None):
        """Oldest item, or None after timeout / once closed."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def close(self):
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self):
        with self._cond:
            return len(self._items)


class RateLatency:
    """Frames per second and latency (ms) over the current diagnostics period."""

    def __init__(self):
        self._lock = threading.Lock()
        self._start = time.monotonic()
        self._latencies = []
        self.total = 0

    def add(self, latency_s):
        with self._lock:
            self._latencies.append(latency_s * 1e3)
            self.total += 1

    def take(self):
        """{'rate_hz', 'latency_ms_mean', 'latency_ms_max'} since the last take; restarts the period."""
        with self._lock:
            now = time.monotonic()
            lat, self._latencies = self._latencies, []
            period, self._start = max(now - self._start, 1e-9), now
        return {'rate_hz': len(lat) / period,
                'latency_ms_mean': sum(lat) / len(lat) if lat else 0.0,
                'latency_ms_max': max(lat) if lat else 0.0}


class DiagnosticsPublisher:
    """Publish one DiagnosticStatus every period from values_fn() -> (level, message, {key: value})."""

    def __init__(self, node, topic, name, values_fn, period=1.0, hardware_id=''):
        self._node = node
        self._name = name
        self._hardware_id = hardware_id or node.get_name()
        self._values_fn = values_fn
        self.publisher = node.create_publisher(DiagnosticArray, topic, 10)
        self.timer = node.create_timer(float(period), self.publish)

    def publish(self):
        level, message, values = self._values_fn()
        now = self._node.get_clock().now().nanoseconds     # sim time when use_sim_time is set
        status = make_status(self._name, self._hardware_id, level, message, values)
        self.publisher.publish(make_array([status], make_header(now)))


def limit_blas_threads(n=1):
    """Cap BLAS threads: on small matrices a threaded BLAS on a busy machine is ~10x slower."""
    import threadpoolctl
    threadpoolctl.threadpool_limits(int(n))
    return True


def run_node(name, make_node, args=None, spin=None, user_errors=(ValueError, ParameterException)):
    """The Jazzy main() of every node: init, build, spin until shutdown; exit status.

    A user error while building (a bad parameter file or value, an unreadable bag) is one
    line on stderr and status 2, never a traceback.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        (spin or rclpy.spin)(node)
    except user_errors as exc:
        print(f'{name}: {exc}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
