"""atomic_io.staged_folder: a folder of outputs appears whole or not at all (the demo's)."""

import pytest

from atmos_warp.atomic_io import staged_folder


def test_a_new_folder_appears_with_all_its_files(tmp_path):
    target = tmp_path / "out" / "demo"
    with staged_folder(target) as folder:
        (folder / "a.png").write_text("a")
        (folder / "b.json").write_text("b")
        assert not target.exists()
    assert sorted(p.name for p in target.iterdir()) == ["a.png", "b.json"]
    assert [p.name for p in target.parent.iterdir()] == ["demo"]  # no staging folder left


def test_a_failure_leaves_no_folder_and_no_file(tmp_path):
    target = tmp_path / "demo"
    with pytest.raises(KeyboardInterrupt):
        with staged_folder(target) as folder:
            (folder / "mask.png").write_text("half")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_an_existing_folder_keeps_other_files_and_gets_the_new_ones(tmp_path):
    target = tmp_path / "demo"
    target.mkdir()
    (target / "mine.txt").write_text("keep")
    (target / "index.html").write_text("old")
    with pytest.raises(RuntimeError):
        with staged_folder(target) as folder:
            (folder / "index.html").write_text("new")
            raise RuntimeError("a stage failed")
    assert (target / "index.html").read_text() == "old"
    with staged_folder(target) as folder:
        (folder / "index.html").write_text("new")
    assert (target / "index.html").read_text() == "new" and (target / "mine.txt").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
