"""Annotation throughput (pairs/s) against the local fake VLM server with simulated latency.

Runs a job through the real openai SDK at each concurrency against
``tests/fake_vlm_server.py --latency L`` in its own process (so the server does not share
this process's GIL). Target: >= 100 pairs/s at concurrency 128 with 1 s latency.

    python benchmarks/annotate_throughput.py [--latency 1] [--concurrency 1 32 128] [--size 80]

Measured on the shared 2-core CPU box (load average ~3), 1 s latency, robodesk prompt, pairs/s
(including job start: pair loading, store writes): 80x80 tiles: 1.0 / 30.1 / 109.6 at concurrency
1 / 32 / 128; 80x80 pixel noise (PNG worst case): 93.9 at 128; 224x224 tiles: 75.1 at 128. The
client spends ~3 ms CPU per pair (PNG encoding, HTTP, SQLite commit), so a quiet core allows ~300/s.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fake_vlm_server import make_run  # noqa: E402

from sensei.annotate.job import JobSettings, open_job, run_job  # noqa: E402
from sensei.annotate.openai_annotator import OpenAIAnnotator  # noqa: E402
from sensei.annotate.prompts import load_prompt  # noqa: E402


def measure(run_dir: Path, base_url: str, concurrency: int, pairs: int, prompt_name: str) -> tuple[float, int]:
    """(pairs/s, pairs labelled) of one fresh job at ``concurrency``."""
    prompt = load_prompt(prompt_name)
    annotator = OpenAIAnnotator("bench", base_url=base_url, api_key_env="SENSEI_BENCH_NO_KEY", timeout=30,
                                max_connections=concurrency)
    settings = JobSettings(job=f"bench-c{concurrency}", num_pairs=pairs, concurrency=concurrency, seed=concurrency)
    store, _ = open_job(run_dir, settings, annotator, prompt)
    start = time.perf_counter()
    result = run_job(run_dir, store, annotator, prompt, settings)
    elapsed = time.perf_counter() - start
    store.close()
    return result.closed / elapsed, result.closed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=1.0, help="server seconds per reply")
    parser.add_argument("--concurrency", type=int, nargs="+", default=[1, 32, 128])
    parser.add_argument("--rounds", type=int, default=8, help="pairs per job = rounds x concurrency (min 8)")
    parser.add_argument("--size", type=int, default=80, help="annotation frame side (MiniHack: 80)")
    parser.add_argument("--prompt", default="robodesk")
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
            print(f"latency {args.latency} s, frames {args.size}x{args.size} {'noise' if args.noise else 'tiles'}, "
                  f"prompt {args.prompt}")
            print(f"{'concurrency':>11}  {'pairs':>5}  {'pairs/s':>8}  {'ideal':>7}")
            for concurrency in args.concurrency:
                pairs = max(8, args.rounds * concurrency)
                rate, done = measure(run_dir, base_url, concurrency, pairs, args.prompt)
                print(f"{concurrency:>11}  {done:>5}  {rate:>8.1f}  {concurrency / args.latency:>7.1f}")
    finally:
        server.terminate()
        server.wait()


if __name__ == "__main__":
    main()
