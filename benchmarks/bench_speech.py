"""Benchmark: offline speech transcription time per command and real-time factor.

Synthesizes commands with espeak-ng + sox (16 kHz mono, 16-bit), then times
``endonav.command.speech.transcribe`` on each (both decoding passes, WAV
reading included). Real-time factor (RTF) = decode time / audio duration.

Run: ``.venv/bin/python benchmarks/bench_speech.py [--repeat 3]``; prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import tempfile
import time
from datetime import date
from pathlib import Path
from statistics import median

COMMANDS = (
    "inspect the left middle turbinate",
    "show me the nasopharynx",
    "examine the left eustachian tube",
    "go to the right middle meatus",
    "show me the torus tubarius",
    "look up a little",
    "withdraw slightly",
    "go deeper",
    "inspect the left middle turbinate and then the middle meatus",
)
NOT_COMMANDS = ("the weather is nice today", "thank you very much")


def synthesize(text: str, out: Path) -> Path:
    raw = out.with_suffix(".raw.wav")
    subprocess.run(["espeak-ng", "-v", "en-us", "-s", "150", "-w", str(raw), text], check=True)
    subprocess.run(["sox", str(raw), "-r", "16000", "-c", "1", "-b", "16", str(out)], check=True)
    return out


def silence(out: Path, seconds: float = 2.0) -> Path:
    subprocess.run(["sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(out), "trim", "0", str(seconds)], check=True)
    return out


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per recording (median reported)")
    args = parser.parse_args()
    if shutil.which("espeak-ng") is None or shutil.which("sox") is None:
        raise SystemExit("needs espeak-ng and sox")

    t0 = time.perf_counter()
    from endonav.command import speech

    c0 = time.process_time()
    speech._decoder()  # model, dictionary additions, grammar and phone loop: paid once per process
    startup_wall, startup_cpu = time.perf_counter() - t0, time.process_time() - c0

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cases = [(t, synthesize(t, tmp / f"c{i}.wav")) for i, t in enumerate(COMMANDS)]
        cases += [(f"(no command) {t}", synthesize(t, tmp / f"o{i}.wav")) for i, t in enumerate(NOT_COMMANDS)]
        cases += [("(no command) 2 s silence", silence(tmp / "silence.wav"))]
        rows = []
        for label, path in cases:
            walls, cpus = [], []
            for _ in range(args.repeat):
                w0, p0 = time.perf_counter(), time.process_time()
                result = speech.transcribe(path)
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - p0)
            rows.append((label, result, median(walls), median(cpus)))

    print("## Speech (`benchmarks/bench_speech.py`)\n")
    print(f"Machine: {os.cpu_count()}-core {platform.machine()}, {cpu_model()} (shared with other jobs); "
          f"{date.today().isoformat()}. pocketsphinx bundled en-us model, espeak-ng en-us 150 wpm → sox "
          f"16 kHz mono. Median of {args.repeat} runs; RTF = time / audio duration. Load average at start: "
          f"{os.getloadavg()[0]:.1f}.\n")
    print(f"Decoder start-up (model, dictionary, grammar, phone loop; once per process): "
          f"{startup_wall:.2f} s wall, {startup_cpu:.2f} s CPU.\n")
    print("| recording | audio s | wall ms | CPU ms | RTF (CPU) | transcript |")
    print("|---|---:|---:|---:|---:|---|")
    for label, r, wall, cpu in rows:
        heard = r.text if r.text is not None else f"— ({r.reason.split(': ', 1)[-1]})"
        print(f"| {label} | {r.duration_s:.2f} | {wall * 1e3:.0f} | {cpu * 1e3:.0f} | {cpu / r.duration_s:.3f} | {heard} |")
    cmd_rows = [row for row in rows if not row[0].startswith("(no command)")]
    rtf = [cpu / r.duration_s for _, r, _, cpu in cmd_rows]
    print(f"\nCommands: median RTF (CPU) {median(rtf):.3f}, worst {max(rtf):.3f}; "
          f"median {median(cpu for *_, cpu in cmd_rows) * 1e3:.0f} ms CPU per command.")


if __name__ == "__main__":
    main()
