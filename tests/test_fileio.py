"""Result files written atomically: the old file or the whole new one, and the same bytes
for the same content."""

from __future__ import annotations

import pickle

import pytest
import torch

from orr_drake.fileio import atomic_torch_save, atomic_write_bytes


def test_the_same_checkpoint_saved_twice_is_the_same_bytes(tmp_path):
    # torch.save names its archive after the file it writes; through a random temp file
    # that made every save of the same weights a different file (and SHA-256).
    obj = {"format": "x", "state_dict": {"w": torch.arange(6.0).reshape(2, 3)}}
    atomic_torch_save(obj, tmp_path / "a.pt")
    atomic_torch_save(obj, tmp_path / "b.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    back = torch.load(tmp_path / "a.pt", weights_only=True)
    assert torch.equal(back["state_dict"]["w"], obj["state_dict"]["w"])
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp left


def test_a_failed_save_leaves_the_old_file(tmp_path):
    path = tmp_path / "c.pt"
    atomic_write_bytes(path, b"old")
    with pytest.raises((AttributeError, TypeError, pickle.PicklingError)):
        atomic_torch_save({"f": lambda: 0}, path)  # not picklable
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]
