"""Median round-trip times of the hot conversions (VGA rgb8 image, 2,000-point label cloud).

Run: .venv/bin/python bench/bench_conversions.py [--reps N]; writes bench/conversions.json.
"""
import argparse
import json
import pathlib
import statistics
import time

import numpy as np

from msg_conversions.clouds import cloud_to_labels, labels_to_cloud, make_labels
from msg_conversions.image import image_to_numpy, numpy_to_image, to_gray8
from msg_conversions.markers import objects_to_markers
from msg_conversions.stamps import make_header

TARGET_MS = 2.0


def _median_ms(fn, reps):
    fn()  # warm-up: first-call imports and allocations
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--reps', type=int, default=200)
    parser.add_argument('--out', default=str(pathlib.Path(__file__).with_name('conversions.json')))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    header = make_header(1, 'camera_optical')
    image = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    labels = make_labels(np.arange(2000), rng.uniform(0, 640, (2000, 2)), rng.integers(-1, 4, 2000))

    def image_round_trip():
        out = image_to_numpy(numpy_to_image(image, 'rgb8', header))
        assert out.shape == image.shape

    def image_to_gray():
        to_gray8(image_to_numpy(numpy_to_image(image, 'rgb8', header)), 'rgb8')

    def cloud_round_trip():
        out = cloud_to_labels(labels_to_cloud(labels, header))
        assert out.shape == labels.shape

    def markers_2000_points():
        groups = [labels['label'] == k for k in range(4)]
        uv = np.stack([labels['u'], labels['v']], axis=1)
        objects_to_markers(range(4), [uv[g] for g in groups], header)

    results = {
        'image_rgb8_640x480_round_trip_ms': _median_ms(image_round_trip, args.reps),
        'image_rgb8_640x480_round_trip_to_gray8_ms': _median_ms(image_to_gray, args.reps),
        'label_cloud_2000_round_trip_ms': _median_ms(cloud_round_trip, args.reps),
        # informational (no target): the per-point geometry_msgs/Point objects cost ~1 us each
        'markers_4_objects_2000_points_ms': _median_ms(markers_2000_points, args.reps),
    }
    results['reps'] = args.reps
    results['target_ms'] = TARGET_MS
    for key, value in results.items():
        if key.endswith('_ms') and key != 'target_ms':
            verdict = '' if key.startswith('markers') else 'ok' if value < TARGET_MS else 'SLOW'
            print(f'{key:45s} {value:8.3f} ms  {verdict}')
    pathlib.Path(args.out).write_text(json.dumps(results, indent=2) + '\n')
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
