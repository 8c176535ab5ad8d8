import copy
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import smooth_demo
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dmpkit as dk
import dmpkit.learning  # noqa: F401  (registers the learning model kinds)
from dmpkit import modelformat
from dmpkit.io import read_demonstration

dmp_from_dict = dk.DMP.from_dict
ROOT = Path(__file__).resolve().parent.parent
# docs/demo: the LASA models of `make demo`; tests/data/models: one file of every kind, written
# before the format moved into the model classes (tests/data/make_models.py)
MODEL_FILES = sorted((ROOT / "docs" / "demo" / "models").glob("*.json")) + sorted(
    (ROOT / "tests" / "data" / "models").glob("*.json")
)


@pytest.fixture(scope="module")
def model():
    return dk.DMP(20, "ijspeert", alpha=30.0).fit(smooth_demo(300))


def test_round_trip_is_exact(model, tmp_path):
    path = tmp_path / "m.json"
    model.save(path)
    back = dk.load(path)
    assert np.array_equal(back.weights, model.weights)
    assert back.hyperparameters() == model.hyperparameters()
    for name in ("start", "goal", "start_velocity"):
        assert np.array_equal(getattr(back, name), getattr(model, name))
    assert back.duration == model.duration and back.dt == model.dt
    # the same parameters give the same motion; a first rollout on a grid is computed without
    # the cached linear map and may differ from later ones in the last bits
    again = dk.DMP.from_dict(model.to_dict())
    for a, b in ((back.rollout(), again.rollout()), (back.rollout(), model.rollout())):
        assert np.array_equal(a.y, b.y) or np.allclose(a.y, b.y, rtol=0, atol=1e-13)
        np.testing.assert_allclose(a.ydd, b.ydd, rtol=0, atol=1e-12 * np.abs(b.ydd).max())
    assert again.to_dict() == model.to_dict()


def test_save_never_overwrites_without_asking(model, tmp_path):
    path = tmp_path / "m.json"
    path.write_text("precious")
    with pytest.raises(dk.InvalidInputError, match="exists"):
        model.save(path)
    assert path.read_text() == "precious"
    model.save(path, overwrite=True)
    assert dk.load(path).n_basis == 20


def test_saving_touches_no_other_file(model, tmp_path, monkeypatch):
    # the temporary file of a save has a unique hidden name: a user's m.json.tmp survives
    (tmp_path / "m.json.tmp").write_text("my notes")
    model.save(tmp_path / "m.json")
    trajectory = model.rollout()
    (tmp_path / "out.csv.tmp").write_text("mine too")
    dk.io.write_trajectory_csv(trajectory, tmp_path / "out.csv")
    assert (tmp_path / "m.json.tmp").read_text() == "my notes"
    assert (tmp_path / "out.csv.tmp").read_text() == "mine too"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "m.json",
        "m.json.tmp",
        "out.csv",
        "out.csv.tmp",
    ]
    assert np.loadtxt(tmp_path / "out.csv", delimiter=",", skiprows=1).shape == (
        trajectory.t.size,
        1 + 3 * trajectory.y.shape[1],
    )
    # a write that fails leaves the old file and no temporary file
    before = (tmp_path / "m.json").read_bytes()

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dk._atomic.os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space"):
        model.save(tmp_path / "m.json", overwrite=True)
    monkeypatch.undo()
    assert (tmp_path / "m.json").read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_save_names_the_path_not_a_temporary_file(model, tmp_path):
    (tmp_path / "adir").mkdir()
    with pytest.raises(dk.InvalidInputError, match="'.*adir' is a folder"):
        model.save(tmp_path / "adir", overwrite=True)
    with pytest.raises(dk.InvalidInputError, match=r"folder '.*nodir' does not exist"):
        model.save(tmp_path / "nodir" / "x.json")
    for flag in ("no", 0, None):  # only a bool says yes or no
        (tmp_path / "m.json").write_text("precious")
        with pytest.raises(dk.InvalidInputError, match="overwrite must be True or False"):
            model.save(tmp_path / "m.json", overwrite=flag)
        assert (tmp_path / "m.json").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "m.json"]


def _mutated(model, path, value):
    data = copy.deepcopy(model.to_dict())
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "word"),
    [
        (("version",), 2, "version"),
        (("format",), "other", "format"),
        (("weights",), KeyError, "weights"),
        (("hyperparameters", "alpha"), -3.0, "alpha"),
        (("hyperparameters", "alpha"), "25", "alpha"),
        (("hyperparameters", "n_basis"), True, "n_basis"),
        (("hyperparameters", "formulation"), "euler", "formulation"),
        (("defaults", "duration"), 0.0, "duration"),
        (("defaults", "goal"), [1.0, 2.0], "goal"),
        (("defaults", "start"), [1.0, "x", 2.0], "start"),
        (("weights",), [[0.0] * 3] * 19, "weights"),
        (("n_dims",), 0, "n_dims"),
        (("space",), "se3", "space"),
    ],
)
def test_malformed_models_raise_model_format_error(model, path, value, word):
    with pytest.raises(dk.ModelFormatError, match=word):
        dmp_from_dict(_mutated(model, path, value))


def test_non_json_and_nan_files(tmp_path, model):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(dk.ModelFormatError, match="JSON"):
        dk.load(p)
    text = json.dumps(model.to_dict()).replace(str(model.duration), "NaN", 1)
    p.write_text(text)
    with pytest.raises(dk.ModelFormatError):
        dk.load(p)
    p.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(dk.ModelFormatError):
        dk.load(p)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-5, 5)
    | st.floats(allow_nan=False)
    | st.text(max_size=4),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzed_models_either_fail_cleanly_or_run(model, data):
    base = model.to_dict()
    keys = [
        ("format",),
        ("version",),
        ("n_dims",),
        ("weights",),
        ("defaults",),
        ("hyperparameters",),
    ]
    keys += [("hyperparameters", k) for k in base["hyperparameters"]]
    keys += [("defaults", k) for k in base["defaults"]]
    mutated = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(keys))
        node = mutated
        ok = True
        for key in path[:-1]:
            if not isinstance(node, dict) or key not in node:
                ok = False
                break
            node = node[key]
        if ok and isinstance(node, dict):
            node[path[-1]] = data.draw(json_values)
    try:
        loaded = dmp_from_dict(mutated)
    except dk.ModelFormatError:
        return
    out = loaded.rollout(dt=loaded.duration / 50)
    assert np.all(np.isfinite(out.y))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_fuzzed_bytes_never_crash_the_loader(tmp_path_factory, blob):
    p = tmp_path_factory.mktemp("fuzz") / "m.json"
    p.write_bytes(blob)
    with pytest.raises(dk.ModelFormatError):
        dk.load(p)


def test_read_demonstration_formats(tmp_path):
    demo = smooth_demo(100)
    csv = tmp_path / "d.csv"
    np.savetxt(csv, np.column_stack([demo.t, demo.y]), delimiter=",", header="t,x,y,z", comments="")
    npz = tmp_path / "d.npz"
    np.savez(npz, t=demo.t, y=demo.y)
    js = tmp_path / "d.json"
    js.write_text(json.dumps({"t": demo.t.tolist(), "y": demo.y.tolist()}))
    for p in (csv, npz, js):
        got = read_demonstration(p)
        assert np.allclose(got.y, demo.y) and np.allclose(got.t, demo.t)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n1,nan\n2,3\n")
    with pytest.raises(dk.InvalidInputError, match="NaN"):
        read_demonstration(bad)
    with pytest.raises(dk.InvalidInputError, match="does not exist"):
        read_demonstration(tmp_path / "missing.csv")


def test_read_demonstration_rows_and_damaged_files_name_the_file(tmp_path):
    demo = smooth_demo(100)
    rows = np.column_stack([demo.t, demo.y])
    (tmp_path / "rows.json").write_text(json.dumps(rows.tolist()))  # README: "time first"
    np.save(tmp_path / "rows.npy", rows)
    for name in ("rows.json", "rows.npy"):
        got = read_demonstration(tmp_path / name)
        assert np.allclose(got.y, demo.y) and np.allclose(got.t, demo.t)
    np.savez(tmp_path / "good.npz", t=demo.t, y=demo.y)
    damaged = (tmp_path / "good.npz").read_bytes()
    cases = {
        "cut.npz": damaged[: len(damaged) // 2],
        "text.npz": b"not a zip at all",
        "text.npy": b"not an array",
        "binary.csv": bytes(range(256)),
        "flat.npy": None,
        "object.json": b'{"x": 1}',
        "ragged.json": b"[[0, 1], [1]]",
        "column.json": b"[[0], [1], [2]]",
    }
    np.save(tmp_path / "flat.npy", demo.t)
    for name, blob in cases.items():
        if blob is not None:
            (tmp_path / name).write_bytes(blob)
        with pytest.raises(dk.InvalidInputError, match=name):
            read_demonstration(tmp_path / name)


def _fuzz_models():
    from test_manifold import T, orientation_demo

    from dmpkit.rhythmic import RhythmicDMP

    t = np.linspace(0, 4, 400)
    spd = np.array([np.diag([1 + s, 2 - s]) for s in np.linspace(0, 1, T.size)])
    return {
        "quaternion": dk.DMP(10, space=dk.UnitQuaternion()).fit((T, orientation_demo())),
        "spd": dk.DMP(10, space=dk.SPD(2)).fit((T, spd)),
        "rhythmic": RhythmicDMP(10).fit(
            dk.Trajectory(t, np.sin(2 * np.pi * t)[:, None]), period=1.0
        ),
    }


_FUZZ = {}


@pytest.mark.parametrize("kind", ["quaternion", "spd", "rhythmic"])
@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzzed_manifold_and_rhythmic_models(kind, data):
    if not _FUZZ:
        _FUZZ.update(_fuzz_models())
    model = _FUZZ[kind]
    base = model.to_dict()
    keys = [(k,) for k in base]
    keys += [("hyperparameters", k) for k in base["hyperparameters"]]
    keys += [("defaults", k) for k in base["defaults"]]
    mutated = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(keys))
        node = mutated
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node[path[-1]] = data.draw(json_values)
    try:
        loaded = _load_any(mutated)
    except dk.ModelFormatError:
        return
    out = (
        loaded.rollout(duration=2.0, dt=0.05)
        if kind == "rhythmic"
        else loaded.rollout(dt=loaded.duration / 20)
    )
    assert np.all(np.isfinite(out.y))


def _load_any(data):
    from dmpkit.rhythmic import RhythmicDMP

    if data.get("format") == "dmpkit.rhythmic_dmp":
        return RhythmicDMP.from_dict(data)
    return dk.ManifoldDMP.from_dict(data)


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_model_files_load_and_save_to_the_same_bytes(path, tmp_path):
    model = dk.load(path)
    assert model.n_dims >= 1
    again = tmp_path / path.name
    model.save(again)
    assert again.read_bytes() == path.read_bytes()
    assert modelformat.from_dict(json.loads(path.read_text())).to_dict() == model.to_dict()


def test_every_kind_has_a_file_and_load_dispatches_by_kind():
    kinds = {json.loads(p.read_text())["format"]: p for p in MODEL_FILES}
    assert (
        set(kinds)
        == set(modelformat.kinds())
        == {
            "dmpkit.dmp",
            "dmpkit.rhythmic_dmp",
            "dmpkit.manifold_dmp",
            "dmpkit.learning.gmr",
            "dmpkit.learning.hsmm",
            "dmpkit.learning.stiffness_profile",
            "dmpkit.learning.weight_distribution",
        }
    )
    for kind, path in kinds.items():
        assert type(dk.load(path)).model_format == kind
    with pytest.raises(dk.ModelFormatError, match="dmpkit.manifold_dmp"):
        modelformat.from_dict({"format": "dmpkit.robot_arm", "version": 1})
    with pytest.raises(dk.ModelFormatError, match="not 'dmpkit.dmp'"):
        dk.DMP.from_dict(json.loads(kinds["dmpkit.rhythmic_dmp"].read_text()))


def test_the_per_kind_io_names_still_work():
    from dmpkit import io

    files = {json.loads(p.read_text())["format"]: json.loads(p.read_text()) for p in MODEL_FILES}
    loaders = {
        io.FORMAT: io.dmp_from_dict,
        io.RHYTHMIC_FORMAT: io.rhythmic_from_dict,
        io.MANIFOLD_FORMAT: io.manifold_from_dict,
    }
    for kind, loader in loaders.items():
        model = loader(files[kind])
        assert io.dmp_to_dict(model) == files[kind]
        other = next(k for k in loaders if k != kind)
        with pytest.raises(dk.ModelFormatError, match=f"is not '{kind}'"):
            loader(files[other])


def test_space_registry_builds_manifold_dmps():
    assert isinstance(dk.DMP(10, space=dk.UnitQuaternion()), dk.ManifoldDMP)
    assert isinstance(dk.DMP(10, space=dk.Euclidean(3)), dk.DMP)
    with pytest.raises(dk.InvalidInputError, match="space must be"):
        dk.DMP(10, space="se3")


def test_absurd_times_are_rejected(model, tmp_path):
    data = model.to_dict()
    data["defaults"]["duration"] = 1e200
    with pytest.raises(dk.ModelFormatError, match="duration"):
        dmp_from_dict(data)
    with pytest.raises(dk.InvalidInputError, match="duration"):
        model.rollout(duration=1e12)
    with pytest.raises(dk.InvalidInputError, match="dt"):
        model.rollout(dt=1e-12)


def test_save_of_something_that_is_not_a_model_names_it(tmp_path):
    with pytest.raises(dk.InvalidInputError, match="model must be a dmpkit model.*ndarray"):
        dk.save(np.zeros(3), tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


def test_datasets_is_an_attribute_of_the_package():
    assert dk.datasets.lasa_names()[0] == "Angle"


@pytest.mark.parametrize(
    "edit",
    [
        lambda d: d["defaults"].__setitem__("duration", 10**400),
        lambda d: d["weights"][0].__setitem__(0, 10**400),
        lambda d: d["hyperparameters"].__setitem__("alpha", -(10**400)),
    ],
)
def test_integers_beyond_the_float_range_are_a_model_format_error(edit):
    # float(10**400) raises OverflowError: it used to escape the strict loader
    data = json.loads((Path(__file__).parent / "data/models/dmp_pastor.json").read_text())
    edit(data)
    with pytest.raises(dk.ModelFormatError, match="too large for a float"):
        dk.modelformat.loads(json.dumps(data))


def test_an_integer_of_too_many_digits_is_a_model_format_error():
    text = '{"format": "dmpkit.dmp", "version": ' + "9" * 5000 + "}"
    with pytest.raises(dk.ModelFormatError, match="cannot be read"):
        dk.modelformat.loads(text)


def test_numbers_too_large_for_the_arithmetic_are_refused(model, tmp_path):
    # 1e308 is finite, but the rollout through it overflowed into NaN without a word
    from dmpkit import _checks

    assert modelformat.MAX_MAGNITUDE == _checks.MAX_MAGNITUDE
    data = model.to_dict()
    data["weights"][0][0] = 1e308
    with pytest.raises(dk.ModelFormatError, match="weights holds a number of magnitude 1e"):
        dk.DMP.from_dict(data)
    data = model.to_dict()
    data["defaults"]["goal"][0] = -1e301
    with pytest.raises(dk.ModelFormatError, match="magnitude"):
        dk.DMP.from_dict(data)
    for call in (
        lambda: model.rollout(goal=[1e308, 0.0, 0.0]),
        lambda: model.rollout(start=[0.0, -1e301, 0.0]),
        lambda: setattr(model.runner(), "goal", [1e308, 0.0, 0.0]),
        lambda: model.runner().step(1e-3, y=[1e305, 0.0, 0.0]),
    ):
        with pytest.raises(dk.InvalidInputError, match="magnitude 1e.*more than dmpkit accepts"):
            call()
    for form in ("pastor", "ijspeert", "final_velocity"):  # within the limit: finite
        dmp = dk.DMP(20, form).fit(smooth_demo(300))
        big = dmp.rollout(goal=[1e300, 0.0, 0.0])
        assert np.all(np.isfinite(big.y)) and abs(big.y[-1, 0] - 1e300) < 0.05 * 1e300
        run = dmp.runner()
        run.goal = [1e300, 0.0, 0.0]
        assert all(np.all(np.isfinite(run.step(1e-3).y)) for _ in range(50))


def test_complex_and_string_arrays_are_refused():
    t = np.linspace(0.0, 1.0, 50)
    with pytest.raises(dk.InvalidInputError, match="y must be real numbers, got an array complex"):
        dk.Trajectory(t, np.stack([t, t], 1) + 1j)
    dmp = dk.DMP(10).fit(dk.Trajectory(t, np.stack([t, t**2], 1)))
    with pytest.raises(dk.InvalidInputError, match="goal must be real numbers"):
        dmp.rollout(goal=np.array(["1", "2"]))


@pytest.mark.parametrize(
    "path", sorted((ROOT / "tests" / "data" / "models").glob("*.json")), ids=lambda p: p.name
)
def test_a_field_the_model_does_not_read_is_an_error(path):
    # the loader is strict: a typo ("alhpa") or a field of another kind was silently ignored
    data = json.loads(path.read_text())
    assert modelformat.from_dict(copy.deepcopy(data)).to_dict() == data  # every field is read
    extra = copy.deepcopy(data)
    extra["typo_field"] = 1
    with pytest.raises(dk.ModelFormatError, match="unknown field 'typo_field'"):
        modelformat.from_dict(extra)
    nested = next((k for k, v in data.items() if isinstance(v, dict)), None)
    if nested is not None:
        extra = copy.deepcopy(data)
        extra[nested]["alhpa"] = 1.0
        # a nested model (a GMR in an HSMM) names the field within itself
        with pytest.raises(dk.ModelFormatError, match=f"unknown field '({nested}.)?alhpa'"):
            modelformat.from_dict(extra)
        cls = type(modelformat.from_dict(data))
        with pytest.raises(dk.ModelFormatError, match="unknown field"):
            cls.from_dict(extra)  # the class's own loader is strict as well
