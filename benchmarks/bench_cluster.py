"""Benchmark of dicpipe on a Dask cluster (dicpipe.cluster, ``--scheduler``).

Run ``python benchmarks/bench_cluster.py [--frames 12] [--size 1000]``; it prints four
tables on stdout (needs ``pip install 'dicpipe[cluster]'``):

- ``throughput``: a fixed-mode sequence of synthetic speckle frames (subset 31, step 5),
  measured serially with a thread budget of 1 (:func:`correlate_sequence`, as
  ``--threads 1``) and on a LocalCluster of 2 workers x 1 thread (:func:`correlate_frames`,
  as ``--scheduler local --jobs 2 --threads 1``), side by side in one run, after one
  warm-up pair in each process (the compiled kernels load once per process); frames per
  second and their ratio, the cores each run got (its CPU seconds over its wall time: on a
  shared machine two workers can get less than two cores) and the mean time per frame; the
  fields must be identical. For comparison, the same frames with the ``--jobs 2`` process
  pool (two processes without Dask, the pool's start and kernel loading included).
- ``overhead``: scheduling cost of empty tasks on the same cluster: one task at a time
  (submit, wait for its result: the latency a frame pays) and many at once (the amortised
  cost per task).
- ``cores``: a pure-Python loop alone and in two processes at once: the throughput ratio
  two processes can reach on this machine at this moment, whatever dicpipe does.
- ``memory``: each worker's peak resident memory after the sequence, against what one
  frame pair needs (the two images, the deformed image's interpolant and the reference
  gradients) and the worker's resident memory after its warm-up pair.

Timings are wall-clock; on the development machine (2 cores shared with other sessions)
they are noisy, and a ratio from one run is what to compare.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _table import table  # noqa: E402

from dicpipe import threads  # noqa: E402
from dicpipe.cluster import PathLoader, correlate_frames, measure_frame  # noqa: E402
from dicpipe.correlate.pipeline import CorrelateOptions  # noqa: E402
from dicpipe.correlate.sequence import correlate_sequence  # noqa: E402
from dicpipe.io.images import read_image  # noqa: E402

SHIFT_PER_FRAME = (0.2, -0.15)  # px (x, y): 2.4 px at frame 12, inside the default search radius


def write_frames(folder: Path, size: int, count: int) -> tuple[Path, list[Path]]:
    """A speckle reference and ``count`` frames shifted by ``SHIFT_PER_FRAME`` each (Fourier shift), 16-bit TIFF."""
    import tifffile
    from scipy import ndimage

    rng = np.random.default_rng(7)
    base = ndimage.gaussian_filter(rng.random((size, size)), 2.0)
    spectrum = np.fft.fft2(base)

    def image(k: int) -> np.ndarray:
        shifted = np.fft.ifft2(ndimage.fourier_shift(spectrum, (SHIFT_PER_FRAME[1] * k, SHIFT_PER_FRAME[0] * k))).real
        scaled = (shifted - base.min()) / (base.max() - base.min())
        return np.clip(np.rint(3000 + 50000 * scaled), 0, 65535).astype(np.uint16)

    reference = folder / "reference.tif"
    tifffile.imwrite(reference, image(0))
    frames = []
    for k in range(1, count + 1):
        frames.append(folder / f"frame{k:03d}.tif")
        tifffile.imwrite(frames[-1], image(k))
    return reference, frames


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _current_rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * resource.getpagesize() / 2**20


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _nothing(value=None):
    return value


def _pair_bytes(reference: np.ndarray, options: CorrelateOptions) -> dict:
    from dicpipe.correlate.icgn import prepare_reference
    from dicpipe.correlate.interp import build_interpolant

    interpolant = build_interpolant(reference, options.resolved()["interpolation"])
    prepared = prepare_reference(reference)
    return {"images": 2 * reference.astype(np.float32).nbytes, "interpolant": interpolant.nbytes,
            "gradients": prepared.image.nbytes + prepared.grad_x.nbytes + prepared.grad_y.nbytes}


def main() -> None:
    import distributed

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--tasks", type=int, default=400, help="empty tasks for the overhead table")
    parser.add_argument("--interpolation", default=None, help="of the deformed image (default: dicpipe's)")
    args = parser.parse_args()
    options = CorrelateOptions(subset_size=31, step=5, interpolation=args.interpolation)
    with tempfile.TemporaryDirectory() as scratch:
        reference_path, frame_paths = write_frames(Path(scratch), args.size, args.frames + 1)
        warmup_path, frame_paths = frame_paths[-1], frame_paths[:-1]
        reference = read_image(reference_path).data
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                      silence_logs=40) as cluster, distributed.Client(cluster) as client:
            client.register_worker_callbacks(setup=_budget_of_one)
            # warm-up: each worker and this process load the compiled kernels once
            workers = list(client.scheduler_info()["workers"])
            client.gather([client.submit(measure_frame, str(reference_path), str(warmup_path), options, None,
                                         workers=[w], pure=False) for w in workers])
            resident = client.run(_current_rss_mb)
            with threads.thread_budget(1):
                correlate_sequence(reference, [PathLoader(str(warmup_path))], options)
                tick, cpu = time.perf_counter(), _cpu_seconds()
                serial = correlate_sequence(reference, [PathLoader(str(p)) for p in frame_paths], options)
                serial_seconds = time.perf_counter() - tick
                serial_cores = (_cpu_seconds() - cpu) / serial_seconds
            # the process pool of --jobs 2 (no Dask): what two processes get on this machine
            tick = time.perf_counter()
            with threads.thread_budget(2):
                pool = correlate_sequence(reference, [PathLoader(str(p)) for p in frame_paths], options, jobs=2)
            pool_seconds = time.perf_counter() - tick
            tick, cpu = time.perf_counter(), sum(client.run(_cpu_seconds).values())
            on_cluster = correlate_frames(client, str(reference_path), reference, [str(p) for p in frame_paths],
                                          options)
            cluster_seconds = time.perf_counter() - tick
            cluster_cores = (sum(client.run(_cpu_seconds).values()) - cpu) / cluster_seconds
            identical = all(np.array_equal(a.field.u, b.field.u, equal_nan=True)
                            and np.array_equal(a.field.v, b.field.v, equal_nan=True)
                            for a, b in zip(serial, on_cluster))
            peaks = client.run(_peak_rss_mb)
            overhead = _overhead(client, args.tasks)
        n_points = int(serial[0].field.valid.size)
        table(f"throughput: {args.frames} frames of {args.size} x {args.size} px, fixed mode, subset 31, step 5, "
              f"{options.resolved()['interpolation']} ({n_points} points per frame)",
              ["run", "seconds", "frames per second", "ratio to serial", "cores used (CPU s / wall s)",
               "mean s per frame", "fields identical"],
              [["serial, --threads 1", serial_seconds, args.frames / serial_seconds, 1.0, serial_cores,
                _mean_frame_seconds(serial), "-"],
               ["--jobs 2 process pool, 1 thread each (no Dask; its start included)", pool_seconds,
                args.frames / pool_seconds, serial_seconds / pool_seconds, "-", _mean_frame_seconds(pool), "-"],
               ["LocalCluster 2 workers x 1 thread", cluster_seconds, args.frames / cluster_seconds,
                serial_seconds / cluster_seconds, cluster_cores, _mean_frame_seconds(on_cluster),
                "yes" if identical else "NO"]])
        table("overhead: empty tasks on the same cluster", ["how", "tasks", "ms per task"], overhead)
        table("cores this machine gives this run: the same pure-Python loop (no dicpipe, no Dask)",
              ["run", "seconds", "throughput ratio"], _cores_available())
        need = _pair_bytes(reference, options)
        pair_mb = sum(need.values()) / 2**20
        rows = [[address.rsplit(":", 1)[-1], resident[address], peaks[address], peaks[address] - resident[address],
                 pair_mb] for address in sorted(peaks)]
        table("memory: per worker (MB)", ["worker port", "resident after warm-up", "peak after the sequence",
                                          "peak - warm-up", "one pair: images + interpolant + gradients"], rows)
        print(f"\none pair: images {need['images'] / 2**20:.1f} MB, interpolant {need['interpolant'] / 2**20:.1f} MB "
              f"({options.resolved()['interpolation']}), reference gradients {need['gradients'] / 2**20:.1f} MB")


def _mean_frame_seconds(results) -> float:
    return float(np.mean([result.seconds for result in results]))


def _spin(_=None) -> float:
    tick = time.perf_counter()
    total = 0
    for k in range(20_000_000):
        total += k
    return time.perf_counter() - tick


def _cores_available() -> list[list]:
    """A pure-Python loop alone and in two processes at once: the throughput two processes get here."""
    import multiprocessing

    alone = _spin()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [0, 1])  # start both processes first
        tick = time.perf_counter()
        pool.map(_spin, [0, 1], chunksize=1)
        both = time.perf_counter() - tick
    return [["one loop alone", alone, 1.0], ["two loops in two processes at once", both, 2 * alone / both]]


def _budget_of_one() -> None:
    if threads.budget() != 1:
        threads.set_thread_budget(1)


def _overhead(client, count: int) -> list[list]:
    client.gather([client.submit(_nothing, k, pure=False) for k in range(20)])  # warm the connection
    latency_tasks = max(10, count // 8)
    tick = time.perf_counter()
    for k in range(latency_tasks):
        client.submit(_nothing, k, pure=False).result()
    one_at_a_time = (time.perf_counter() - tick) / latency_tasks
    tick = time.perf_counter()
    client.gather([client.submit(_nothing, k, pure=False) for k in range(count)])
    many = (time.perf_counter() - tick) / count
    return [["one at a time (submit, wait for the result)", latency_tasks, 1000 * one_at_a_time],
            ["all at once, amortised", count, 1000 * many]]


if __name__ == "__main__":
    main()
