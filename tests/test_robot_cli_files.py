"""``dmpkit sim -o DIR --overwrite`` replaces only the files its own file list says it wrote.

The defect (new-user trial): ``dmpkit sim held -o o2 --overwrite --gif`` replaced the user's
``o2/robot_held.png`` and ``o2/robot_held.gif``, which ``.dmpkit-sim-files.json`` did not list.
The scene runner is replaced by a fake that writes what the real one writes, except in the
last test, which runs the fastest real scene (the 2-link drawing arm, no pybullet) to check
that the names the check predicts are the names the scene writes."""

import json
import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

pytest.importorskip("pinocchio")
pytest.importorskip("pybullet")

from dmpkit.cli import main  # noqa: E402
from dmpkit.robot import scenes  # noqa: E402
from dmpkit.robot.cli import MANIFEST, _is_plain_name, _outputs  # noqa: E402


@pytest.fixture
def ran(monkeypatch):
    """Fake ``held`` and ``force`` scenes; the list records each run (scene, folder)."""
    calls = []

    def fake(name):
        def run(output_dir=None, gif=False, **kw):
            calls.append((name, output_dir))
            result = scenes.SceneResult(name, {"x": 1.0})
            if output_dir is not None:
                for file in _outputs(name, gif):
                    path = output_dir / file
                    path.write_bytes(f"dmpkit sim run {len(calls)}".encode())
                    result.files.append(path)
            return result

        return run

    for name in ("held", "force"):
        monkeypatch.setitem(scenes.SCENES, name, fake(name))
    return calls


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_the_trials_case_is_refused_before_the_scene_runs(tmp_path, ran, capsys):
    o2 = tmp_path / "o2"
    o2.mkdir()
    (o2 / "robot_held.png").write_bytes(b"mine\n")
    (o2 / "robot_held.gif").write_bytes(b"mine\n")
    assert main(["sim", "held", "-o", str(o2), "--overwrite", "--gif"]) == 2
    err = capsys.readouterr().err
    assert ran == []  # nothing ran
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "robot_held.png" in lines[0] and "robot_held.gif" in lines[0]
    assert "move them or choose another folder" in lines[0]
    # byte for byte what the user had, and nothing written (no file list either)
    assert _snapshot(o2) == {"robot_held.png": b"mine\n", "robot_held.gif": b"mine\n"}


def test_a_hand_made_output_is_refused_and_other_files_do_not_matter(tmp_path, ran, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "robot_force.png").write_bytes(b"hand-made")
    (out / "robot_force.gif").write_bytes(b"not an output without --gif")
    assert main(["sim", "force", "-o", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "robot_force.png" in err and "robot_force.gif" not in err and ran == []
    assert (out / "robot_force.png").read_bytes() == b"hand-made"
    # the same folder, the hand-made PNG moved away: runs, and keeps the unrelated GIF
    (out / "robot_force.png").rename(tmp_path / "robot_force.png")
    assert main(["sim", "force", "-o", str(out), "--overwrite"]) == 0
    assert ran == [("force", out)]
    assert (out / "robot_force.gif").read_bytes() == b"not an output without --gif"


def test_all_checks_every_scenes_outputs_before_the_first_runs(tmp_path, ran, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "robot_drawing.png").write_bytes(b"mine")  # the last scene of 'all'
    assert main(["sim", "all", "-o", str(out), "--overwrite"]) == 2
    assert ran == [] and "robot_drawing.png" in capsys.readouterr().err


def test_a_rerun_with_overwrite_replaces_its_own_outputs(tmp_path, ran, capsys):
    out = tmp_path / "out"
    assert main(["sim", "held", "-o", str(out), "--gif"]) == 0
    assert (out / "robot_held.png").read_bytes() == b"dmpkit sim run 1"
    listed = json.loads((out / MANIFEST).read_text())
    assert listed == {"held": ["robot_held.png", "robot_held.gif"]}
    (out / "notes.txt").write_text("the user's")
    # without --overwrite the folder that holds files is refused, as before
    assert main(["sim", "held", "-o", str(out), "--gif"]) == 2
    assert "--overwrite" in capsys.readouterr().err and len(ran) == 1
    assert main(["sim", "held", "-o", str(out), "--gif", "--overwrite"]) == 0
    assert (out / "robot_held.png").read_bytes() == b"dmpkit sim run 2"
    assert (out / "robot_held.gif").read_bytes() == b"dmpkit sim run 2"
    # a run without --gif removes the earlier GIF (it would look like this run's), and says so
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 0
    assert "removed" in capsys.readouterr().out
    assert not (out / "robot_held.gif").exists()
    assert (out / "robot_held.png").read_bytes() == b"dmpkit sim run 3"
    assert (out / "notes.txt").read_text() == "the user's"
    assert json.loads((out / MANIFEST).read_text()) == {"held": ["robot_held.png"]}


def test_a_damaged_file_list_cannot_touch_files_outside_the_folder(tmp_path, ran, capsys):
    out = tmp_path / "out"
    assert main(["sim", "held", "-o", str(out)]) == 0
    outside = tmp_path / "x"
    outside.write_bytes(b"outside")
    sub = out / "sub"
    sub.mkdir()
    (sub / "robot_held.png").write_bytes(b"in a sub-folder")
    (out / "notes.txt").write_bytes(b"the user's")
    hostile = [
        "../x",
        str(outside),
        "/etc/passwd",
        "sub/robot_held.png",
        "..",
        ".",
        "",
        "notes.txt",  # a plain name, but not a file dmpkit sim held writes
        7,
    ]
    listing = {"held": ["robot_held.png", *hostile], "force": ["../x"], "nosuch": ["x"]}
    (out / MANIFEST).write_text(json.dumps(listing))
    before = {p: p.read_bytes() for p in (outside, sub / "robot_held.png", out / "notes.txt")}
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert "ignored '../x'" in err and "ignored '/etc/passwd'" in err
    assert "ignored 'notes.txt'" in err and "'nosuch'" in err
    for path, data in before.items():
        assert path.read_bytes() == data
    assert (out / "robot_held.png").read_bytes() == b"dmpkit sim run 2"  # its own: replaced
    # the list written back names only what dmpkit sim wrote
    assert json.loads((out / MANIFEST).read_text()) == {"held": ["robot_held.png"], "force": []}


def test_an_unreadable_file_list_lists_nothing(tmp_path, ran, capsys):
    out = tmp_path / "out"
    assert main(["sim", "held", "-o", str(out)]) == 0
    (out / MANIFEST).write_text("{not json")
    # its own PNG is no longer listed: refused like any file it did not write
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "not a file list" in err and "robot_held.png" in err
    assert (out / "robot_held.png").read_bytes() == b"dmpkit sim run 1"


def test_links_at_an_output_name_or_the_list_are_never_followed(tmp_path, ran, capsys):
    out = tmp_path / "out"
    assert main(["sim", "held", "-o", str(out)]) == 0
    target = tmp_path / "target.png"
    target.write_bytes(b"the user's")
    (out / "robot_held.png").unlink()
    (out / "robot_held.png").symlink_to(target)  # listed, but not a file dmpkit sim wrote
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 2
    assert target.read_bytes() == b"the user's" and len(ran) == 1
    (out / "robot_held.png").unlink()
    (out / "robot_held.png").symlink_to(tmp_path / "missing.png")  # a dangling link
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 2
    assert not (tmp_path / "missing.png").exists() and len(ran) == 1
    (out / "robot_held.png").unlink()
    listing = tmp_path / "elsewhere.json"
    listing.write_text("{}")
    (out / MANIFEST).unlink()
    (out / MANIFEST).symlink_to(listing)
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 2
    assert MANIFEST in capsys.readouterr().err
    assert listing.read_text() == "{}" and len(ran) == 1


@given(st.text(alphabet=st.sampled_from("ab./\\\0~ "), max_size=8))
def test_a_name_the_list_may_act_on_is_a_file_directly_in_the_folder(name):
    if _is_plain_name(name):
        assert os.path.dirname(name) == "" and name not in ("", ".", "..")
        assert os.path.normpath(os.path.join("out", name)) == os.path.join("out", name)


def test_the_predicted_names_are_the_names_a_real_scene_writes(tmp_path):
    # the fastest scene (2-link arm, no physics engine); the check and the removal rely on
    # _outputs naming every file a scene writes
    result = scenes.drawing_scene(output_dir=tmp_path, gif=True)
    assert sorted(p.name for p in result.files) == sorted(_outputs("drawing", True))
    for name in ("parabola", "held"):
        assert f"robot_{name}.png" in _outputs(name, False)
    assert "robot_parabola_path.png" in _outputs("parabola", False)


def test_a_run_cut_short_leaves_files_the_next_overwrite_may_replace(tmp_path, monkeypatch):
    # the file list was written only after a scene returned: a run killed while encoding its
    # GIF left robot_held.png unlisted, and the next --overwrite refused it as the user's
    out = tmp_path / "out"

    def killed(output_dir=None, gif=False, **kw):
        (output_dir / "robot_held.png").write_bytes(b"half a run")
        raise KeyboardInterrupt

    monkeypatch.setitem(scenes.SCENES, "held", killed)
    with pytest.raises(KeyboardInterrupt):
        main(["sim", "held", "-o", str(out), "--gif"])
    listed = json.loads((out / MANIFEST).read_text())
    assert "robot_held.png" in listed["held"]

    def whole(output_dir=None, gif=False, **kw):
        result = scenes.SceneResult("held", {"x": 1.0})
        for file in _outputs("held", gif):
            (output_dir / file).write_bytes(b"a whole run")
            result.files.append(output_dir / file)
        return result

    monkeypatch.setitem(scenes.SCENES, "held", whole)
    assert main(["sim", "held", "-o", str(out), "--overwrite"]) == 0
    assert (out / "robot_held.png").read_bytes() == b"a whole run"
