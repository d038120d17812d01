"""Checkpoints: nested numpy + JSON round trip, atomic replacement, clear errors for corrupt files."""
import os

import numpy as np
import pytest

from mlsh_core import checkpoint


def test_round_trip_nested_state(tmp_path):
    rng = np.random.default_rng(1)
    state = {"a": np.arange(5, dtype=np.float32), "b": [{"c": np.eye(2)}, 3, "x", None],
             "rng": rng.bit_generator.state, "big": 2**100, "flag": True, "scalar": np.float32(1.5)}
    checkpoint.save(tmp_path / "c.mlsh", state)
    out = checkpoint.load(tmp_path / "c.mlsh")
    np.testing.assert_array_equal(out["a"], state["a"])
    assert out["a"].dtype == np.float32
    np.testing.assert_array_equal(out["b"][0]["c"], np.eye(2))
    assert out["b"][1:] == [3, "x", None] and out["big"] == 2**100 and out["flag"] is True and out["scalar"] == 1.5
    restored = np.random.default_rng()
    restored.bit_generator.state = out["rng"]
    assert restored.random() == rng.random()


def test_failed_write_keeps_the_previous_checkpoint(tmp_path):
    path = tmp_path / "c.mlsh"
    checkpoint.save(path, {"x": np.ones(3)})
    with pytest.raises(TypeError):
        checkpoint.save(path, {"x": np.zeros(3), "bad": object()})
    np.testing.assert_array_equal(checkpoint.load(path)["x"], np.ones(3))
    assert os.listdir(tmp_path) == ["c.mlsh"]  # no temporary file left behind


@pytest.mark.parametrize("content", [b"", b"not a zip at all", b"PK\x03\x04garbage"])
def test_corrupt_file_gives_a_clear_error(tmp_path, content):
    path = tmp_path / "c.mlsh"
    path.write_bytes(content)
    with pytest.raises(checkpoint.CheckpointError, match="corrupt or unreadable"):
        checkpoint.load(path)


def test_missing_and_truncated_files(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint"):
        checkpoint.load(tmp_path / "none.mlsh")
    path = tmp_path / "c.mlsh"
    checkpoint.save(path, {"x": np.ones(1000)})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.load(path)
