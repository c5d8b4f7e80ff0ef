"""Annotation throughput (pairs/s) against the local fake VLM server with simulated latency.

Runs a job through the real openai SDK at each concurrency against
``tests/fake_vlm_server.py --latency L`` in its own process (so the server does not share
this process's GIL). Target: >= 100 pairs/s at concurrency 128 with 1 s latency.

    python benchmarks/annotate_throughput.py [--latency 1] [--concurrency 1 32 128] [--size 80] \
        [--image-format png|jpeg]

Besides pairs/s it prints the client's CPU milliseconds per pair (this process: encoding, HTTP,
SQLite; the server runs in another process) and how many frames were encoded, since each distinct
frame is encoded once. Results are in benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fake_vlm_server import make_run  # noqa: E402
from sensei.labeling.job import JobSettings, open_job, run_job  # noqa: E402
from sensei.labeling.openai_annotator import OpenAIAnnotator  # noqa: E402
from sensei.labeling.prompts import load_prompt  # noqa: E402


def measure(run_dir: Path, base_url: str, concurrency: int, pairs: int, prompt_name: str, image_format: str,
            jpeg_quality: int) -> dict:
    """pairs/s, pairs labelled, client CPU ms per pair and frames encoded of one fresh job at ``concurrency``."""
    prompt = load_prompt(prompt_name)
    annotator = OpenAIAnnotator("bench", base_url=base_url, api_key_env="SENSEI_BENCH_NO_KEY", timeout=30,
                                max_connections=concurrency, image_format=image_format, jpeg_quality=jpeg_quality)
    settings = JobSettings(job=f"bench-{image_format}-c{concurrency}", num_pairs=pairs, concurrency=concurrency,
                           seed=concurrency)
    store, _ = open_job(run_dir, settings, annotator, prompt)
    start, start_cpu = time.perf_counter(), time.process_time()
    result = run_job(run_dir, store, annotator, prompt, settings)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    store.close()
    return {"rate": result.closed / elapsed, "pairs": result.closed, "cpu_ms": 1e3 * cpu / max(result.closed, 1),
            "encoded": annotator.encoder.encoded}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=1.0, help="server seconds per reply")
    parser.add_argument("--concurrency", type=int, nargs="+", default=[1, 32, 128])
    parser.add_argument("--rounds", type=int, default=8, help="pairs per job = rounds x concurrency (min 8)")
    parser.add_argument("--size", type=int, default=80, help="annotation frame side (MiniHack: 80)")
    parser.add_argument("--prompt", default="robodesk")
    parser.add_argument("--image-format", choices=("png", "jpeg"), default="png")
    parser.add_argument("--jpeg-quality", type=int, default=90)
    parser.add_argument("--noise", action="store_true", help="pixel-noise frames (worst case for PNG) "
                                                             "instead of game-like tiles")
    args = parser.parse_args()

    server = subprocess.Popen([sys.executable, str(ROOT / "tests" / "fake_vlm_server.py"), "--latency",
                               str(args.latency)], stdout=subprocess.PIPE, text=True)
    try:
        port = int(server.stdout.readline())
        base_url = f"http://127.0.0.1:{port}/v1"
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = Path(tmp)
            make_run(run_dir, episodes=40, episode_len=50, size=args.size, tiles=not args.noise)
            print(f"latency {args.latency} s, frames {args.size}x{args.size} {'noise' if args.noise else 'tiles'} "
                  f"as {args.image_format}, prompt {args.prompt}, load average {os.getloadavg()[0]:.1f}")
            print(f"{'concurrency':>11}  {'pairs':>5}  {'pairs/s':>8}  {'ideal':>7}  "
                  f"{'cpu ms/pair':>11}  {'encoded':>7}")
            for concurrency in args.concurrency:
                pairs = max(8, args.rounds * concurrency)
                r = measure(run_dir, base_url, concurrency, pairs, args.prompt, args.image_format, args.jpeg_quality)
                print(f"{concurrency:>11}  {r['pairs']:>5}  {r['rate']:>8.1f}  {concurrency / args.latency:>7.1f}  "
                      f"{r['cpu_ms']:>11.1f}  {r['encoded']:>7}")
    finally:
        server.terminate()
        server.wait()


if __name__ == "__main__":
    main()
