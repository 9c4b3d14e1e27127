"""
Benchmark: our Zhang-Suen thinning against OpenCV contrib's, on 640x480 masks.

Run it through ``bash benchmarks/run_bench_thinning.sh``: OpenCV's thinning is in
opencv-contrib-python-headless, which clashes with the project's opencv-python-headless, so
the script builds a separate venv (.venv-bench) for it. Run directly with the project's venv,
it times our thinning only and exits with status 2.

Masks (all 640x480):
- one person: synthetic silhouettes made of filled capsules and ellipses drawn with cv2, about
  350 px tall and 150-220 px wide (a 1.75 m adult about 2.6 m from a Kinect v1), seeded
  random poses and positions;
- three people: three such silhouettes at scales 0.6-1.1 (different distances), some
  overlapping;
- the skimage horse, inverted and resized to 640x480;
- every real depth frame in test/data/real_depth, thresholded to 0 < depth < 2500 mm.

For each group it prints the median and p99 of one call (over all calls on all masks of the
group), ours and OpenCV's (single-threaded, as on one core, and with OpenCV's default thread
count), the speed-up ratios, and whether the outputs are identical; then the agreement on
thousands of random small masks, and numba's compile time (empty cache) and cached start-up,
each in a fresh process.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:
    import cv2
except ImportError:                       # pragma: no cover - both venvs have some cv2
    sys.exit('bench_thinning: no cv2 in this environment')

from mvee_avoidance.core.perception.thinning import zhang_suen

REPO = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT = 640, 480
DEPTH_RANGE_MM = (0, 2500)                # foreground: 0 < depth < 2500 mm


def _capsule(img, p, q, thickness):
    """Draw a filled capsule (segment p-q, diameter ``thickness`` px) into ``img``."""
    p = tuple(int(round(v)) for v in p)
    q = tuple(int(round(v)) for v in q)
    radius = max(int(round(thickness / 2)), 1)
    cv2.line(img, p, q, 255, thickness=2 * radius, lineType=cv2.LINE_8)
    cv2.circle(img, p, radius, 255, thickness=-1, lineType=cv2.LINE_8)
    cv2.circle(img, q, radius, 255, thickness=-1, lineType=cv2.LINE_8)


def _limb(img, start, angles, lengths, thicknesses):
    """Draw a chain of capsules from ``start``; angles in radians from straight down."""
    p = np.asarray(start, dtype=float)
    heading = 0.0
    for angle, length, thickness in zip(angles, lengths, thicknesses):
        heading += angle
        q = p + length * np.array([np.sin(heading), np.cos(heading)])
        _capsule(img, p, q, thickness)
        p = q
    return p


def draw_person(img, feet_x, feet_y, scale, rng):
    """
    Draw one standing person, about 350 * scale px tall, in a seeded random pose.

    Body sizes for scale 1 are those of a 1.75 m adult at 200 px/m (about 2.6 m from a
    Kinect v1). ``rng`` is a numpy Generator.
    """
    s = scale

    def at(dx, dy):
        return feet_x + s * dx, feet_y + s * dy

    lean = rng.uniform(-0.08, 0.08)
    cx, cy = at(0, -235)
    cv2.ellipse(img, (int(cx), int(cy)), (int(42 * s), int(68 * s)), np.degrees(lean), 0, 360,
                255, thickness=-1, lineType=cv2.LINE_8)                      # torso
    hx, hy = at(0, -170)
    cv2.ellipse(img, (int(hx), int(hy)), (int(34 * s), int(22 * s)), 0, 0, 360, 255,
                thickness=-1, lineType=cv2.LINE_8)                           # hips
    _capsule(img, at(0, -310), at(0, -290), 18 * s)                          # neck
    head = at(rng.uniform(-4, 4), -330)
    cv2.circle(img, (int(head[0]), int(head[1])), int(20 * s), 255, -1, cv2.LINE_8)
    for side in (-1, 1):
        shoulder = at(side * 40, -282)
        hand = _limb(img, shoulder,
                     [side * rng.uniform(0.05, 0.7), side * rng.uniform(0.0, 0.6)],
                     [60 * s, 55 * s], [22 * s, 17 * s])
        cv2.circle(img, (int(hand[0]), int(hand[1])), int(10 * s), 255, -1, cv2.LINE_8)
        hip = at(side * 17, -172)
        ankle = _limb(img, hip, [side * rng.uniform(-0.05, 0.3), -side * rng.uniform(0, 0.3)],
                      [82 * s, 80 * s], [31 * s, 23 * s])
        _capsule(img, ankle, (ankle[0] + side * 16 * s, ankle[1] + 6 * s), 12 * s)  # foot


def person_masks(n_people, count, seed):
    """``count`` 640x480 uint8 (0/255) masks with ``n_people`` seeded random people each."""
    rng = np.random.default_rng(seed)
    masks = []
    for _ in range(count):
        img = np.zeros((HEIGHT, WIDTH), dtype=np.uint8)
        if n_people == 1:
            scales = [rng.uniform(0.95, 1.1)]
            xs = [rng.uniform(120, 520)]
        else:
            scales = rng.uniform(0.6, 1.1, size=n_people)
            xs = np.sort(rng.uniform(90, 550, size=n_people))
        for x, scale in zip(xs, scales):
            draw_person(img, x, rng.uniform(395, 470), scale, rng)
        masks.append(img)
    return masks


def horse_mask():
    """Return the skimage horse (black on white, inverted to foreground) resized to 640x480."""
    from skimage import data
    horse = (~data.horse()).astype(np.uint8) * 255
    return cv2.resize(horse, (WIDTH, HEIGHT), interpolation=cv2.INTER_NEAREST)


#: Real sensor frames of people kept with the tests (README and licences there).
REAL_DEPTH = REPO / 'test' / 'data' / 'real_depth'


def depth_masks():
    """(name, mask) for every real depth frame, thresholded to the foreground range."""
    out = []
    for path in sorted(REAL_DEPTH.glob('*/*.png')):
        depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if depth is None or depth.shape != (HEIGHT, WIDTH):
            sys.exit(f'bench_thinning: cannot read a 640x480 depth image from {path}')
        mask = ((depth > DEPTH_RANGE_MM[0]) & (depth < DEPTH_RANGE_MM[1])).astype(np.uint8) * 255
        out.append((f'{path.parent.name}/{path.stem}', mask))
    return out


def time_calls(fn, mask, repeats):
    """Seconds per call of ``fn(mask)``, ``repeats`` samples after one warm-up call."""
    fn(mask)
    samples = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn(mask)
        samples[k] = time.perf_counter() - t0
    return samples


def opencv_thinning(mask):
    return cv2.ximgproc.thinning(mask, thinningType=cv2.ximgproc.THINNING_ZHANGSUEN)


def random_small_agreement(count, seed):
    """How many of ``count`` seeded random small masks OpenCV and we thin identically."""
    rng = np.random.default_rng(seed)
    same = 0
    for _ in range(count):
        h, w = rng.integers(1, 31, size=2)
        mask = (rng.random((h, w)) < rng.random()).astype(np.uint8) * 255
        same += np.array_equal(zhang_suen(mask), opencv_thinning(mask) != 0)
    return same, count


def compile_times():
    """(import s, first call s) in fresh processes: with an empty numba cache, then cached."""
    code = ('import time; t0 = time.perf_counter();'
            'from mvee_avoidance.core.perception.thinning import zhang_suen; import numpy as np;'
            't1 = time.perf_counter(); zhang_suen(np.ones((5, 5), bool));'
            't2 = time.perf_counter(); print(t1 - t0, t2 - t1)')
    results = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache,
                   PYTHONPATH=os.pathsep.join([str(REPO)] + sys.path[1:]))
        for _ in range(2):
            out = subprocess.run([sys.executable, '-c', code], env=env, check=True,
                                 capture_output=True, text=True).stdout.split()
            results.append((float(out[0]), float(out[1])))
    return results


def stats_ms(samples):
    return 1e3 * np.median(samples), 1e3 * np.percentile(samples, 99)


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--repeats', type=int, default=200, help='calls of ours per mask')
    parser.add_argument('--cv-repeats', type=int, default=15, help='calls of OpenCV per mask')
    parser.add_argument('--masks', type=int, default=8, help='synthetic masks per group')
    args = parser.parse_args()

    have_baseline = hasattr(cv2, 'ximgproc')
    (cold_import, cold_call), (warm_import, warm_call) = compile_times()
    print(f'numba compile: cold (empty cache) import {cold_import:.2f} s + first call '
          f'{cold_call:.2f} s; cached: import {warm_import:.2f} s + first call {warm_call:.3f} s')
    print(f'cv2 {cv2.__version__}, ximgproc: {have_baseline}, '
          f'default threads: {cv2.getNumThreads()}')

    groups = [('one person', [(f'p1-{k}', m) for k, m in
                              enumerate(person_masks(1, args.masks, seed=1))]),
              ('three people', [(f'p3-{k}', m) for k, m in
                                enumerate(person_masks(3, args.masks, seed=3))]),
              ('horse 640x480', [('horse', horse_mask())]),
              ('real depth <2.5 m', depth_masks())]
    default_threads = cv2.getNumThreads()

    header = (f'{"masks":<18} {"n":>2} {"fg px":>7} | {"ours med":>8} {"p99":>7} | '
              f'{"cv1 med":>8} {"p99":>7} {"x med":>6} {"x p99":>6} | '
              f'{"cvN med":>8} {"x med":>6} | identical')
    print('\ntimes in ms; cv1 = OpenCV on 1 thread, cvN = OpenCV default threads; '
          'x = OpenCV time / ours')
    print(header)
    print('-' * len(header))
    all_identical = True
    for label, named in groups:
        ours, cv_one, cv_def = [], [], []
        identical, mismatch_px = 0, []
        for name, mask in named:
            ours.append(time_calls(zhang_suen, mask, args.repeats))
            if not have_baseline:
                continue
            cv2.setNumThreads(1)
            cv_one.append(time_calls(opencv_thinning, mask, args.cv_repeats))
            cv2.setNumThreads(default_threads)
            cv_def.append(time_calls(opencv_thinning, mask, args.cv_repeats))
            differ = int(np.count_nonzero(zhang_suen(mask) != (opencv_thinning(mask) != 0)))
            identical += differ == 0
            if differ:
                mismatch_px.append(f'{name}: {differ} px')
        fg = int(np.mean([np.count_nonzero(m) for _, m in named]))
        o_med, o_p99 = stats_ms(np.concatenate(ours))
        line = f'{label:<18} {len(named):>2} {fg:>7} | {o_med:>8.3f} {o_p99:>7.3f} | '
        if have_baseline:
            c_med, c_p99 = stats_ms(np.concatenate(cv_one))
            d_med, _ = stats_ms(np.concatenate(cv_def))
            line += (f'{c_med:>8.2f} {c_p99:>7.2f} {c_med / o_med:>6.1f} {c_p99 / o_p99:>6.1f} | '
                     f'{d_med:>8.2f} {d_med / o_med:>6.1f} | {identical}/{len(named)}')
            all_identical &= identical == len(named)
        print(line)
        for m in mismatch_px:
            print(f'    differs from OpenCV: {m}')
    if not have_baseline:
        print('\ncv2.ximgproc is not in this environment: no baseline. '
              'Run bash benchmarks/run_bench_thinning.sh for the comparison.')
        return 2
    print(f'\nours == OpenCV ZHANGSUEN on every mask above: {all_identical}')
    same, count = random_small_agreement(count=3000, seed=9)
    print(f'ours == OpenCV ZHANGSUEN on {same}/{count} random images of 1..30 px a side '
          '(random densities, foreground on the image borders included)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
