"""recover_swap: what a killed build of a directory leaves beside it is undone by the next writer."""

from __future__ import annotations

from rhinovla_data.contract.atomic import recover_swap, staging_dir, swap_into_place


def test_a_swap_cut_between_its_two_renames_puts_the_old_target_back(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "v").write_text("1")
    staged = staging_dir(target)
    staged.mkdir()
    (staged / "v").write_text("2")
    aside = staging_dir(target, "old")
    target.rename(aside)  # swap_into_place's first rename; killed before the second
    notes = recover_swap(target)
    assert (target / "v").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert notes[0] == f"put the previous out back from {aside.name} (a replace of it was interrupted)"
    assert notes[1] == f"removed {staged.name}, left by an interrupted run"


def test_a_leftover_old_copy_is_removed_when_the_new_target_is_in_place(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "v").write_text("2")
    (tmp_path / ".out.old-12345678").mkdir()
    (tmp_path / ".other.partial-12345678").mkdir()  # another output's: not ours to touch
    assert recover_swap(target) == ["removed .out.old-12345678, left by an interrupted run"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.partial-12345678", "out"]
    assert recover_swap(target) == []


def test_swap_into_place_leaves_nothing_beside_the_target(tmp_path):
    target = tmp_path / "out"
    for v in ("1", "2"):
        staged = staging_dir(target)
        staged.mkdir()
        (staged / "v").write_text(v)
        swap_into_place(staged, target)
    assert (target / "v").read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
