"""Outputs are never overwritten silently: an existing file is refused unless --force, and a folder of
outputs (a render's) is owned by what wrote it and cleaned of nothing else."""

from __future__ import annotations

import json

import pytest

from glad_rl.outputs import OwnedFolder, listing, refuse_existing


def tree(root) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_an_existing_output_is_refused_naming_it_unless_forced(tmp_path):
    onnx, side = tmp_path / "p.onnx", tmp_path / "p.json"
    refuse_existing("--out", onnx, [onnx, side], force=False)  # neither exists
    side.write_text("mine")
    with pytest.raises(ValueError) as err:
        refuse_existing("--out", onnx, [onnx, side], force=False)
    assert str(err.value) == f"--out {onnx}: {side} exists; pass --force to overwrite it, or another --out"
    onnx.write_text("mine")
    with pytest.raises(ValueError, match=rf"^--out {onnx} exists; pass --force"):
        refuse_existing("--out", onnx, [onnx, side], force=False)
    refuse_existing("--out", onnx, [onnx, side], force=True)
    with pytest.raises(ValueError, match="is a directory, not a file"):  # not even with --force
        refuse_existing("--out", tmp_path, [tmp_path], force=True)


def test_listing_names_three_and_counts_the_rest(tmp_path):
    for name in "edcba":
        (tmp_path / name).touch()
    assert listing(tmp_path) == "a, b, c and 2 more"


def test_a_new_or_empty_folder_becomes_an_output_and_lists_what_it_wrote(tmp_path):
    out = tmp_path / "new" / "render"
    with OwnedFolder(out, "render") as folder:
        folder.file("frame_00000.png").write_text("f0")
        folder.file("strip.png").write_text("s")
    marker = json.loads((out / ".glad_rl_render").read_text())
    assert marker == {"kind": "render", "files": ["frame_00000.png", "strip.png"]}
    (tmp_path / "empty").mkdir()
    OwnedFolder(tmp_path / "empty", "render").check()


def test_an_earlier_output_is_refused_and_with_force_only_its_files_go(tmp_path):
    out = tmp_path / "r"
    with OwnedFolder(out, "render") as folder:
        for i in range(9):
            folder.file(f"frame_{i:05d}.png").write_text("old")
    (out / "notes.txt").write_text("mine")  # the user's, beside the render
    with pytest.raises(ValueError, match=rf"^--out {out} holds an earlier render \(9 files\); pass --force"):
        OwnedFolder(out, "render").check()
    with OwnedFolder(out, "render", force=True) as folder:
        folder.file("frame_00000.png").write_text("new")
    assert tree(out) == [".glad_rl_render", "frame_00000.png", "notes.txt"]
    assert (out / "frame_00000.png").read_text() == "new" and (out / "notes.txt").read_text() == "mine"


def test_a_foreign_folder_or_a_file_is_refused(tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "cat.png").write_text("mine")
    with pytest.raises(ValueError, match="is a folder that is not a render output \\(it holds cat.png\\)"):
        OwnedFolder(tmp_path / "photos", "render", force=True).check()
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="is a file, not a directory"):
        OwnedFolder(tmp_path / "f", "render").check()


def test_a_failed_output_leaves_nothing_and_a_marker_never_reaches_outside(tmp_path):
    out = tmp_path / "a" / "b"
    with pytest.raises(KeyboardInterrupt), OwnedFolder(out, "render") as folder:
        folder.file("frame_00000.png").write_text("half")
        raise KeyboardInterrupt
    assert tree(tmp_path) == []  # not even the folders it created
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / ".glad_rl_render").write_text(json.dumps({"files": ["../victim.txt"]}))
    with OwnedFolder(tmp_path / "r", "render", force=True):
        pass
    assert victim.read_text() == "mine"
