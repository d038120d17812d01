"""Faults a training run must survive without losing anything, on a tiny Moving Bandits run.

1. kill -9 at random moments (a third of them inside a checkpoint write), each followed by --resume; the
   finished run is compared with an uninterrupted one (metrics.csv byte for byte, the final checkpoint).
2. Byte flips and truncations of a checkpoint: each damaged file either loads the same state or is
   refused by ``mlsh --resume`` with exit 2 and one line.
3. Disk full mid-run: the run folder on a tmpfs (needs root and ``mount -t tmpfs``), filled to the last
   byte after 10 iterations; the run must stop with exit 74 and a loadable checkpoint, and a resume once
   space is free must finish identically.

Targets: 0 runs lost, 0 unloadable checkpoints, 0 tracebacks, final metrics identical.

    python benchmarks/faults.py [--kills 20] [--damages 200] [--seed 0] [--parts kills,damages,disk]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RUN = ["--task", "moving_bandits", "--groups", "2", "--envs-per-group", "4", "--rollout-steps", "40",
       "--warmup", "2", "--joint", "1", "--checkpoint-every", "1", "--seed", "3"]
STEPS = 4000  # 50 iterations
FILL_AFTER = 10  # iterations before the disk is filled
SLOW_FSYNC = 0.25  # seconds a child waits after each checkpoint fsync, so that some kills land inside a write


def child(argv: list[str]) -> int:
    """The mlsh CLI with checkpoint writes slowed between fsync and rename (the window a kill must not harm)."""
    real = os.fsync

    def slow(fd: int) -> None:
        real(fd)
        time.sleep(SLOW_FSYNC)

    os.fsync = slow
    from mlsh_core.cli import main

    return main(argv)


def mlsh(*args: str, slow: bool = False) -> subprocess.Popen:
    cmd = [sys.executable, __file__, "--child", *args] if slow else [sys.executable, "-m", "mlsh_core.cli", *args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen) -> tuple[int, str]:
    _, err = proc.communicate(timeout=600)
    return proc.returncode, err


def states_equal(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and np.array_equal(a, b, equal_nan=True))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(states_equal(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(states_equal(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)


def reference(root: Path) -> Path:
    out = root / "reference"
    code, err = finish(mlsh(*RUN, "--total-steps", str(STEPS), "--out", str(out)))
    assert code == 0, err
    return out


# ---- 1. kill -9 --------------------------------------------------------------------------------------------

def kills(root: Path, ref: Path, n: int, rng: random.Random) -> dict[str, object]:
    from mlsh_core import checkpoint

    out = root / "killed"
    stats = {"kills": 0, "inside checkpoint write": 0, "before first checkpoint": 0, "runs lost": 0,
             "unloadable checkpoints": 0, "tracebacks": 0, "orphan tmp files seen": 0}
    for i in range(n):
        first = not (out / "checkpoint.mlsh").exists()
        args = ([*RUN, "--total-steps", str(STEPS), "--out", str(out), *(["--overwrite"] if out.exists() else [])]
                if first else ["--resume", str(out), "--total-steps", str(STEPS)])
        proc = mlsh(*args, slow=True)
        inside = i % 3 == 0
        deadline = time.time() + 300
        if inside:  # wait for a checkpoint write in progress
            while proc.poll() is None and not list(out.glob("checkpoint.mlsh.*.tmp")) and time.time() < deadline:
                time.sleep(0.002)
        else:  # wait for the run to be training, then a random moment
            size = (out / "metrics.csv").stat().st_size if (out / "metrics.csv").exists() else -1
            while proc.poll() is None and time.time() < deadline:
                if (out / "metrics.csv").exists() and (out / "metrics.csv").stat().st_size != size:
                    break
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 1.5))
        if proc.poll() is not None:  # it finished first: start again from its end is pointless
            code, err = finish(proc)
            stats["tracebacks"] += "Traceback" in err
            if code != 0:
                stats["runs lost"] += 1
            break
        tmp_now = bool(list(out.glob("checkpoint.mlsh.*.tmp")))
        proc.send_signal(signal.SIGKILL)
        _, err = finish(proc)
        stats["kills"] += 1
        stats["inside checkpoint write"] += tmp_now
        stats["tracebacks"] += "Traceback" in err
        stats["orphan tmp files seen"] += bool(list(out.glob("checkpoint.mlsh.*.tmp")))
        if (out / "checkpoint.mlsh").exists():
            try:
                checkpoint.load(out / "checkpoint.mlsh")
            except checkpoint.CheckpointError:
                stats["unloadable checkpoints"] += 1
        else:
            stats["before first checkpoint"] += 1
    code, err = finish(mlsh("--resume", str(out), "--total-steps", str(STEPS)))
    stats["tracebacks"] += "Traceback" in err
    if code != 0:
        stats["runs lost"] += 1
        print(err, file=sys.stderr)
    stats["final metrics.csv identical"] = (out / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    stats["final checkpoint identical"] = states_equal(checkpoint.load(out / "checkpoint.mlsh"),
                                                       checkpoint.load(ref / "checkpoint.mlsh"))
    stats["orphan tmp files left"] = len(list(out.glob("checkpoint.mlsh.*.tmp")))
    return stats


# ---- 2. damaged checkpoints ----------------------------------------------------------------------------------

def damages(root: Path, ref: Path, n: int, rng: random.Random) -> dict[str, object]:
    from mlsh_core import checkpoint
    from mlsh_core.cli import main

    good = (ref / "checkpoint.mlsh").read_bytes()
    state = checkpoint.load(ref / "checkpoint.mlsh")
    stats = {"damaged files": 0, "byte flips": 0, "truncations": 0, "loaded intact": 0, "refused (exit 2)": 0,
             "loaded but different": 0, "other exception": 0, "tracebacks": 0}
    run = root / "damaged"
    shutil.copytree(ref, run)
    for _ in range(n):
        data = bytearray(good)
        if rng.random() < 0.5:
            stats["byte flips"] += 1
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] ^= rng.randint(1, 255)
        else:
            stats["truncations"] += 1
            data = data[:rng.randrange(len(data))]
        (run / "checkpoint.mlsh").write_bytes(bytes(data))
        stats["damaged files"] += 1
        try:
            loaded = checkpoint.load(run / "checkpoint.mlsh")
            stats["loaded intact" if states_equal(loaded, state) else "loaded but different"] += 1
        except checkpoint.CheckpointError:
            pass
        except Exception:  # noqa: BLE001 - counted: the reader must raise nothing else
            stats["other exception"] += 1
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(["--resume", str(run), "--total-steps", str(STEPS)])
        except Exception:  # noqa: BLE001
            stats["tracebacks"] += 1
            continue
        if code == 2:
            stats["refused (exit 2)"] += 1
            stats["tracebacks"] += err.getvalue().count("\n") != 1
    return stats


# ---- 3. disk full --------------------------------------------------------------------------------------------

def disk_full(root: Path, ref: Path) -> dict[str, object]:
    """The run on a tmpfs that is filled to the last byte once the run has done FILL_AFTER iterations."""
    from mlsh_core import checkpoint

    mnt = root / "tmpfs"
    mnt.mkdir()
    size = 16 * 2**20
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True,
                         text=True)
    if res.returncode != 0:
        return {"skipped": f"mount -t tmpfs failed: {res.stderr.strip()}"}
    try:
        out, filler = mnt / "run", mnt / "filler"
        proc = mlsh(*RUN, "--total-steps", str(STEPS), "--out", str(out))
        while proc.poll() is None and (not (out / "metrics.csv").exists()
                                       or len((out / "metrics.csv").read_text().splitlines()) < 1 + 2 * FILL_AFTER):
            time.sleep(0.05)
        with open(filler, "wb") as f:  # fill the disk
            with contextlib.suppress(OSError):
                while True:
                    f.write(b"\0" * 65536)
                    f.flush()
        code, err = finish(proc)
        last = err.strip().splitlines()[-1] if err.strip() else ""
        stats = {"tmpfs": f"{size // 2**20} MiB, filled after iteration {FILL_AFTER}", "exit status when full": code,
                 "tracebacks": int("Traceback" in err), "one-line message": last.startswith("mlsh: error:"),
                 "message": last[:150]}
        try:
            stats["checkpoint at env steps"] = checkpoint.load(out / "checkpoint.mlsh")["env_steps"]
            stats["checkpoint loadable"] = True
        except checkpoint.CheckpointError:
            stats["checkpoint loadable"] = False
        filler.unlink()
        code, err = finish(mlsh("--resume", str(out), "--total-steps", str(STEPS)))
        stats["resume exit (space freed)"] = code
        stats["tracebacks"] += "Traceback" in err
        stats["final metrics.csv identical"] = (out / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
        stats["final checkpoint identical"] = states_equal(checkpoint.load(out / "checkpoint.mlsh"),
                                                           checkpoint.load(ref / "checkpoint.mlsh"))
        return stats
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def table(title: str, stats: dict[str, object]) -> str:
    width = max(len(k) for k in stats)
    return "\n".join([f"{title}", *(f"  {k.ljust(width)}  {v}" for k, v in stats.items())])


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(child(sys.argv[2:]))
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--damages", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--parts", default="kills,damages,disk", help="comma-separated subset of kills,damages,disk")
    args = p.parse_args()
    parts = set(args.parts.split(","))
    rng = random.Random(args.seed)
    start = time.time()
    with tempfile.TemporaryDirectory(prefix="mlsh-faults-") as tmp:
        root = Path(tmp)
        ref = reference(root)
        print(f"config: mlsh {' '.join(RUN)} --total-steps {STEPS}; "
              f"uninterrupted reference in {time.time() - start:.0f}s",
              flush=True)
        if "kills" in parts:
            print(table(f"kill -9 ({args.kills} tries, each followed by --resume)", kills(root, ref, args.kills, rng)),
                  flush=True)
        if "damages" in parts:
            print(table(f"damaged checkpoints ({args.damages})", damages(root, ref, args.damages, rng)), flush=True)
        if "disk" in parts:
            print(table("disk full (tmpfs)", disk_full(root, ref)), flush=True)
    print(f"total {time.time() - start:.0f}s")


if __name__ == "__main__":
    main()
