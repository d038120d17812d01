"""Run logs: ``metrics.csv`` (one row per group-iteration), TensorBoard event files, a progress bar.

The TensorBoard writer is a few lines of protobuf and TFRecord framing in plain Python, so the core
needs neither TensorFlow nor torch to produce event files that TensorBoard reads.
"""
from __future__ import annotations

import csv
import io
import math
import os
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

# ---- metrics.csv -------------------------------------------------------------------------------


class MetricsCSV:
    """Appends rows; when a row brings a new column (a learner's first loss), rewrites with the wider header."""

    def __init__(self, path: str | os.PathLike, keep_until_iteration: int | None = None) -> None:
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] = []
        if self.path.exists() and keep_until_iteration is not None:
            with open(self.path, newline="") as f:
                text = f.read()
            if text and not text.endswith("\n"):
                text = text[:text.rfind("\n") + 1]  # a line cut by a kill or a full disk: never a row
            reader = csv.DictReader(io.StringIO(text, newline=""))
            self.columns = list(reader.fieldnames or [])
            # rows past the checkpoint were written by a run that died before its next checkpoint
            self.rows = [r for r in reader if _complete(r) and int(r["iteration"]) < keep_until_iteration]
        self._rewrite()

    def append(self, rows: Iterable[Mapping[str, Any]]) -> None:
        rows = [dict(r) for r in rows]
        new = [k for r in rows for k in r if k not in self.columns]
        self.rows.extend(rows)
        if new:
            self.columns.extend(dict.fromkeys(new))
            self._rewrite()
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.columns).writerows(rows)

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.path)


def _complete(row: Mapping[str, Any]) -> bool:
    """A whole row: no cell missing or extra (a torn line has fewer), an integer iteration, and the cells
    every trainer row sets (group, env_steps) set."""
    if None in row or any(v is None for v in row.values()):
        return False
    keys = ["iteration", *(k for k in ("group", "env_steps") if k in row)]
    return all(str(row[k]).strip().lstrip("-").isdigit() for k in keys)


def format_value(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return value


# ---- TensorBoard -------------------------------------------------------------------------------

def _crc32c_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = _CRC_TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def _masked_crc(data: bytes) -> int:
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
    out = bytearray()
    n &= (1 << 64) - 1
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, wire: int, payload: bytes) -> bytes:
    return _varint((number << 3) | wire) + payload


def _bytes_field(number: int, data: bytes) -> bytes:
    return _field(number, 2, _varint(len(data)) + data)


def _event(wall_time: float, step: int, *, file_version: str | None = None,
           scalars: Mapping[str, float] | None = None) -> bytes:
    """An ``Event`` protobuf: wall_time=1 (double), step=2 (int64), file_version=3, summary=5."""
    msg = _field(1, 1, struct.pack("<d", wall_time)) + _field(2, 0, _varint(step))
    if file_version is not None:
        msg += _bytes_field(3, file_version.encode())
    if scalars:
        values = b"".join(_bytes_field(1, _bytes_field(1, tag.encode()) + _field(2, 5, struct.pack("<f", v)))
                          for tag, v in scalars.items())
        msg += _bytes_field(5, values)
    return msg


def _records(data: bytes) -> Iterable[tuple[int, bytes]]:
    """(end offset, event bytes) of each whole TFRecord with good checksums; stops at the first torn one."""
    pos = 0
    while pos + 12 <= len(data):
        header = data[pos:pos + 8]
        (n,) = struct.unpack("<Q", header)
        end = pos + 12 + n + 4
        if (struct.unpack("<I", data[pos + 8:pos + 12])[0] != _masked_crc(header) or end > len(data)
                or struct.unpack("<I", data[end - 4:end])[0] != _masked_crc(data[pos + 12:end - 4])):
            return
        yield end, data[pos + 12:end - 4]
        pos = end


def _event_step(event: bytes) -> int:
    """The ``step`` field (2, varint) of an Event protobuf; 0 when it has none."""
    pos = 0
    while pos < len(event):
        key, pos = _read_varint(event, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _read_varint(event, pos)
            if number == 2:
                return value
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        elif wire == 2:
            size, pos = _read_varint(event, pos)
            pos += size
        else:
            break
    return 0


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while pos < len(data):
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            break
    return value, pos


def truncate_events(logdir: str | os.PathLike, max_step: int) -> None:
    """Cut the event files in ``logdir`` to the events of steps <= ``max_step`` (and drop a torn last record):
    after a resume from the checkpoint at ``max_step`` env steps, the steps a dead run logged past it would
    otherwise show twice in TensorBoard."""
    for path in sorted(Path(logdir).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        keep = 0
        for end, event in _records(data):
            if _event_step(event) > max_step:
                break
            keep = end
        if keep < len(data):
            with open(path, "r+b") as f:
                f.truncate(keep)


class TensorBoardWriter:
    def __init__(self, logdir: str | os.PathLike) -> None:
        Path(logdir).mkdir(parents=True, exist_ok=True)
        name = f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}.{os.getpid()}"
        self._file = open(Path(logdir) / name, "ab")
        self._write(_event(time.time(), 0, file_version="brain.Event:2"))

    def _write(self, data: bytes) -> None:
        header = struct.pack("<Q", len(data))
        self._file.write(header + struct.pack("<I", _masked_crc(header)) + data + struct.pack("<I", _masked_crc(data)))

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        finite = {k: float(v) for k, v in values.items() if isinstance(v, (int, float)) and math.isfinite(v)}
        if finite:
            self._write(_event(time.time(), step, scalars=finite))

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


# ---- progress ----------------------------------------------------------------------------------

class Progress:
    """tqdm on a terminal when it is installed; otherwise a plain line every ``every`` seconds."""

    def __init__(self, total: int, initial: int = 0, every: float = 10.0) -> None:
        self.total, self.n, self.every = total, initial, every
        self._bar = None
        self._last = time.time()
        if sys.stderr.isatty():
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=total, initial=initial, unit="step", unit_scale=True, dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, steps: int, status: str) -> None:
        self.n += steps
        if self._bar is not None:
            self._bar.update(steps)
            self._bar.set_postfix_str(status, refresh=False)
        elif time.time() - self._last >= self.every:
            self._last = time.time()
            print(f"[mlsh] {self.n}/{self.total} env steps  {status}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
