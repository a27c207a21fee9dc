from pathlib import Path

import pytest

from vgswarm.detector.mix import has_tiny_drone, tiny_drone_mix, write_mix
from vgswarm.errors import ConfigError


def _dataset(root: Path, rows: list[str]) -> Path:
    (root / "labels" / "train").mkdir(parents=True)
    for i, text in enumerate(rows):
        (root / "labels" / "train" / f"{i:03d}.txt").write_text(text)
    return root


def test_crops_with_tiny_drones_all_come_first_then_random_others(tmp_path):
    tiny = "0 0.5 0.5 0.005 0.01\n"  # a captor 3.2 x 6.4 px in a 640 px crop
    big = "0 0.5 0.5 0.05 0.02\n2 0.1 0.1 0.001 0.5\n"  # a 32 x 13 px captor, a thin pillar
    a = _dataset(tmp_path / "a", [tiny, big, big, "1 0.2 0.2 0.004 0.5\n", ""])
    b = _dataset(tmp_path / "b", [big, tiny, big, big])
    assert has_tiny_drone(a / "labels/train/000.txt", 640, 5.0)
    assert not has_tiny_drone(a / "labels/train/001.txt", 640, 5.0)  # pillars do not count
    mix = tiny_drone_mix([a, b], total=6, seed=3)
    names = {(p.parent.parent.parent.name, p.stem) for p in mix}
    assert len(mix) == 6 and len(names) == 6
    assert {("a", "000"), ("a", "003"), ("b", "001")} <= names
    assert mix == tiny_drone_mix([a, b], total=6, seed=3)
    assert mix != tiny_drone_mix([a, b], total=6, seed=4)
    assert len(tiny_drone_mix([a, b], total=2)) == 2  # fewer than the tiny ones: a sample
    yaml = write_mix(tmp_path / "mix", [a, b], total=6, seed=3)
    listed = (tmp_path / "mix" / "train.txt").read_text().split()
    assert listed == [str(p) for p in mix] and "names:\n  0: captor" in yaml.read_text()


def test_a_dataset_without_training_labels_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="no training labels"):
        tiny_drone_mix([tmp_path])
