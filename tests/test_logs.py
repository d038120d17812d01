"""metrics.csv widening and truncation on resume; TensorBoard files that TensorBoard itself reads."""
import csv

import pytest

from mlsh_core.logs import MetricsCSV, TensorBoardWriter, crc32c


def test_crc32c_known_value():
    assert crc32c(b"123456789") == 0xE3069283


def test_metrics_csv_widens_header_and_drops_rows_past_a_checkpoint(tmp_path):
    path = tmp_path / "metrics.csv"
    log = MetricsCSV(path)
    log.append([{"iteration": 0, "a": 1}])
    log.append([{"iteration": 1, "a": 2, "b": 3}, {"iteration": 2, "a": 4}])
    rows = list(csv.DictReader(open(path)))
    assert [r["b"] for r in rows] == ["", "3", ""]
    MetricsCSV(path, keep_until_iteration=2)
    assert [r["iteration"] for r in csv.DictReader(open(path))] == ["0", "1"]


def test_tensorboard_reads_our_event_file(tmp_path):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    w = TensorBoardWriter(tmp_path)
    w.scalars(10, {"return/warmup": 1.5, "loss": float("nan")})
    w.scalars(20, {"return/warmup": 2.5})
    w.close()
    acc = event_accumulator.EventAccumulator(str(tmp_path))
    acc.Reload()
    assert acc.Tags()["scalars"] == ["return/warmup"]
    assert [(e.step, e.value) for e in acc.Scalars("return/warmup")] == [(10, 1.5), (20, 2.5)]
