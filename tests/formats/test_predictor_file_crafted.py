"""Crafted model files (trusted types, hostile content): refused with one line, never a crash.

Each case starts from a real model written by `save_predictor` and tampers with it the way an
attacker would: the zip's members edited directly (tree arrays, node counts), a zip bomb, or
the loaded dict re-dumped with a wrong structure. The loader must raise a `FormatError`
naming the file (and the tree/node); `predict-quality` runs in a subprocess so that a
segfault shows as a negative return code and fails the test.
"""

import io
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import skops.io as sio

from mapqual.core.base.errors import FormatError, PredictorError
from mapqual.core.stats.grid import StatsGrid
from mapqual.core.stats.predictor import FEATURES, train_quality_models
from mapqual.formats.products import predictor_file as pf
from mapqual.formats.products.stats_file import save_stats_npz


def _dataset(rng, n=160):
    n_obs = rng.integers(1, 60, n).astype(float)
    r_min = rng.uniform(0.5, 20, n)
    sigma = rng.uniform(0, 0.6, n)
    return {
        "set": np.where(np.arange(n) % 2 == 0, "occ", "empty"),
        "quality": 1.0 / n_obs + 0.02 * r_min - 0.3 * sigma + rng.normal(0, 0.01, n),
        "n_obs": n_obs,
        "r_min": r_min,
        "n_omega": rng.integers(1, 33, n).astype(float),
        "sigma_theta": sigma,
    }


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A real 3-tree model (both sets) written by the project's own trainer and writer."""
    models, _ = train_quality_models(_dataset(np.random.default_rng(5)), n_estimators=3, n_repeats=2)
    return pf.save_predictor(models, tmp_path_factory.mktemp("model") / "model.skops", {"producer": "test"})


def _schema(path):
    with zipfile.ZipFile(path) as z:
        return json.loads(z.read("schema.json"))


def _tree_node(schema, k=0, set_name="occ"):
    """The schema node of tree ``k``'s ``Tree`` in the 'all' group's ``set_name`` forest."""
    forest = schema["content"]["groups"]["content"]["all"]["content"][set_name]["content"]["forest"]
    est = forest["content"]["content"]["estimators_"]["content"][k]
    return est["content"]["content"]["tree_"]["content"]["content"]


def _rewrite(src, dst, schema=None, arrays=None, compression=zipfile.ZIP_STORED, extra=None):
    """Copy the zip ``src`` to ``dst``, editing schema.json (a function of the parsed JSON)
    and .npy members (name -> function of the loaded array)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", compression=compression) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "schema.json" and schema is not None:
                data = json.dumps(schema(json.loads(data))).encode()
            elif arrays and info.filename in arrays:
                buf = io.BytesIO()
                np.save(buf, arrays[info.filename](np.load(io.BytesIO(data))), allow_pickle=False)
                data = buf.getvalue()
            zout.writestr(info.filename, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dst


def _tamper_nodes(model, dst, edit, k=0):
    """Edit tree ``k``'s node array (a structured array: left_child, right_child, feature,
    threshold, ...) in place of the file's own."""
    name = _tree_node(_schema(model), k)["nodes"]["file"]

    def change(nodes):
        nodes = nodes.copy()
        edit(nodes)
        return nodes

    return _rewrite(model, dst, arrays={name: change})


def _split_child(nodes):
    """A split node other than the root (the root's left child is one in these trees)."""
    i = int(nodes["left_child"][0])
    assert nodes["left_child"][i] != -1, "the test tree is too shallow"
    return i


def _set(field, i, value):
    def edit(nodes):
        nodes[field][i(nodes) if callable(i) else i] = value

    return edit


def _reroute_to_sibling(nodes):  # node 0's right child := the left child's left child
    nodes["right_child"][0] = nodes["left_child"][_split_child(nodes)]


def _first_leaf(nodes):
    return int(np.flatnonzero(nodes["left_child"] == -1)[0])


TREE_CASES = {
    "feature 10^9": (_set("feature", 0, 10**9), r"tree 0 node 0 splits on feature 1000000000"),
    "negative feature": (_set("feature", 0, -7), r"tree 0 node 0 splits on feature -7"),
    "leaf with a feature": (
        _set("feature", _first_leaf, 1),
        r"tree 0 node \d+ splits on feature 1;.*-2 at a leaf",
    ),
    "child out of range": (_set("left_child", 0, 10**6), r"tree 0 node 0 has children \(1000000, "),
    "child -5": (_set("right_child", 0, -5), r"tree 0 node 0 has children \(1, -5\)"),
    "child is itself": (_set("left_child", _split_child, 1), r"tree 0 node 1 has children \(1, "),
    "child points back": (_set("right_child", _split_child, 0), r"tree 0 node 1 has children \(\d+, 0\)"),
    "one leaf mark": (_set("left_child", _split_child, -1), r"tree 0 node 1 has children \(-1, \d+\)"),
    "two parents": (_reroute_to_sibling, r"tree 0 is not a tree"),
    "threshold nan": (_set("threshold", 0, np.nan), r"tree 0 node 0 has threshold nan"),
    "threshold inf": (_set("threshold", _split_child, np.inf), r"tree 0 node 1 has threshold inf"),
}


@pytest.mark.parametrize("case", sorted(TREE_CASES))
def test_tampered_tree_arrays_are_refused(model, tmp_path, case):
    edit, message = TREE_CASES[case]
    bad = _tamper_nodes(model, tmp_path / "bad.skops", edit)
    with pytest.raises(FormatError, match=r"bad\.skops: group 'all' set 'occ' " + message):
        pf.load_predictor(bad)


def test_tampered_node_count_value_and_shapes_are_refused(model, tmp_path):
    node = _tree_node(_schema(model), 1, "empty")
    n = int(json.loads(node["node_count"]["content"]))

    def count(value):
        def edit(schema):
            c = _tree_node(schema, 1, "empty")["node_count"]
            c["content"], c["__id__"] = str(value), 1  # a fresh id: skops shares objects by id
            return schema

        return edit

    for value in (0, -3):  # no node, or a negative count (a view of negative length)
        bad = _rewrite(model, tmp_path / "count.skops", schema=count(value))
        with pytest.raises(
            FormatError,
            match=rf"count\.skops: group 'all' set 'empty' tree 1 has node_count {value} for arrays of {n} ",
        ):
            pf.load_predictor(bad)
    # more nodes than the arrays hold: scikit-learn clamps the count to the arrays (same model)
    bundle = pf.load_predictor(_rewrite(model, tmp_path / "more.skops", schema=count(n + 1000)))
    assert bundle.groups["all"]["empty"].forest_.estimators_[1].tree_.node_count == n
    # a value that is not finite; a value array of the wrong shape (scikit-learn refuses it)
    values = node["values"]["file"]

    def nan_leaf(v):
        v = v.copy()
        v[-1, 0, 0] = np.nan
        return v

    bad = _rewrite(model, tmp_path / "value.skops", arrays={values: nan_leaf})
    with pytest.raises(FormatError, match=rf"set 'empty' tree 1 node {n - 1} has value nan"):
        pf.load_predictor(bad)
    bad = _rewrite(model, tmp_path / "shape.skops", arrays={values: lambda v: np.repeat(v, 2, axis=2)})
    with pytest.raises(FormatError, match=r"shape\.skops: corrupt model file.*shape"):
        pf.load_predictor(bad)
    # shorter node and value arrays than the tree needs: children point past the end
    nodes = node["nodes"]["file"]
    bad = _rewrite(
        model,
        tmp_path / "short.skops",
        arrays={nodes: lambda a: a[:3].copy(), values: lambda v: v[:3].copy()},
    )
    with pytest.raises(
        FormatError, match=r"short\.skops: group 'all' set 'empty' tree 1 node \d has children"
    ):
        pf.load_predictor(bad)


def _redump(model, dst, edit):
    """The model's dict (only trusted types) loaded, edited and written back with skops."""
    obj = sio.load(model, trusted=pf.TRUSTED_TYPES)
    edit(obj)
    sio.dump(obj, dst)
    return dst


def _occ(obj):
    return obj["groups"]["all"]["occ"]


def _put(getter, key, value):
    def edit(obj):
        getter(obj)[key] = value

    return edit


def _forest_attr(name, value):
    def edit(obj):
        setattr(_occ(obj)["forest"], name, value)

    return edit


def _tree_attr(name, value):
    def edit(obj):
        setattr(_occ(obj)["forest"].estimators_[2], name, value)

    return edit


STRUCTURE_CASES = {
    "forest a string": (_put(_occ, "forest", "forest"), r"group 'all' set 'occ' forest is a str"),
    "forest a dict": (_put(_occ, "forest", {"trees": []}), r"set 'occ' forest is a dict"),
    "no forest": (lambda o: _occ(o).pop("forest"), r"set 'occ' lacks \['forest'\]"),
    "groups a list": (_put(lambda o: o, "groups", ["all"]), r"groups is list"),
    "set a string": (_put(lambda o: o["groups"], "all", "occ"), r"group 'all' is not a named mapping"),
    "state a list": (_put(lambda o: o["groups"]["all"], "occ", [1, 2]), r"set 'occ' is not a named"),
    "features a number": (_put(lambda o: o, "features", 4), r"features is 4"),
    "features differ": (_put(_occ, "features", ["a", "b", "c", "d"]), r"set 'occ' features are \['a'"),
    "format_version text": (_put(lambda o: o, "format_version", "one"), r"format_version is 'one'"),
    "provenance not JSON": (_put(lambda o: o, "provenance", "{nope"), r"provenance is not the JSON"),
    "versions a list": (_put(lambda o: o, "versions", ["1.0"]), r"versions is not a mapping"),
    "unknown hyperparameter": (
        _put(lambda o: _occ(o)["hyperparameters"], "random_state", 3),
        r"set 'occ' hyperparameters are",
    ),
    "x_min too short": (_put(_occ, "x_min", np.zeros(3)), r"set 'occ' x_min is not 4 finite numbers"),
    "x_max nan": (_put(_occ, "x_max", np.full(4, np.nan)), r"set 'occ' x_max is not 4 finite"),
    "y_min text": (_put(_occ, "y_min", "0"), r"set 'occ' y_min is '0'"),
    "n_train text": (_put(_occ, "n_train", "ten"), r"set 'occ' random_state or n_train"),
    "n_features_in_ 3": (_forest_attr("n_features_in_", 3), r"forest has n_features_in_ 3"),
    "n_estimators 0": (
        _forest_attr("n_estimators", 0),
        r"forest has n_features_in_ 4, n_outputs_ 1, n_estimators 0",
    ),
    "estimators_ a string": (_forest_attr("estimators_", "trees"), r"forest has no list of fitted trees"),
    "n_jobs text": (_forest_attr("n_jobs", "many"), r"forest cannot predict"),
    "tree a string": (
        lambda o: _occ(o)["forest"].estimators_.__setitem__(1, "tree"),
        r"set 'occ' tree 1 is a str, expected a DecisionTreeRegressor",
    ),
    "tree_ missing": (_tree_attr("tree_", None), r"tree 2 has a tree_ of type NoneType"),
    "tree n_features_in_": (_tree_attr("n_features_in_", 9), r"tree 2 has n_features_in_"),
}


@pytest.mark.parametrize("case", sorted(STRUCTURE_CASES))
def test_wrong_structure_is_refused(model, tmp_path, case):
    edit, message = STRUCTURE_CASES[case]
    bad = _redump(model, tmp_path / "bad.skops", edit)
    with pytest.raises(FormatError, match=r"bad\.skops: .*" + message) as err:
        pf.load_predictor(bad)
    assert isinstance(err.value, PredictorError) and "\n" not in str(err.value)


def _write_padded(model, dst, size):
    """The model deflated, with ``size`` blanks after schema.json's JSON (still valid JSON)."""
    with zipfile.ZipFile(model) as zin, zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "schema.json":
                data = data + b" " * size
            zout.writestr(info.filename, data)
    return dst


def test_zip_bombs_are_refused_before_skops_reads_them(model, tmp_path, monkeypatch):
    # deflated (not what save_predictor writes, but a zip tool might): still a model
    deflated = _rewrite(model, tmp_path / "deflated.skops", compression=zipfile.ZIP_DEFLATED)
    assert deflated.stat().st_size < model.stat().st_size
    assert pf.load_predictor(deflated).features == FEATURES
    # real size: 8 MiB of blanks deflate ~1000:1 (the 1.6 GB schema.json is the same ratio)
    bomb = _write_padded(model, tmp_path / "bomb.skops", 8 << 20)
    assert bomb.stat().st_size < 200_000
    with pytest.raises(
        FormatError, match=r"bomb\.skops: zip member 'schema\.json' inflates [\d,]+ bytes to 8,"
    ):
        pf.load_predictor(bomb)

    def never(*a, **k):
        raise AssertionError("skops read a zip that should have been refused")

    monkeypatch.setattr(sio, "get_untrusted_types", never)
    monkeypatch.setattr(sio, "load", never)
    with pytest.raises(FormatError, match="zip member 'schema.json'"):
        pf.load_predictor(bomb)
    # the total: members that inflate beyond MAX_INFLATED_BYTES (lowered here) are refused,
    # a stored file (nothing to inflate: at most its own size) never is
    monkeypatch.setattr(pf, "MAX_INFLATED_BYTES", 1000)
    with pytest.raises(
        FormatError, match=r"deflated\.skops: the zip members inflate to [\d,]+ bytes, more than"
    ):
        pf.load_predictor(deflated)
    monkeypatch.undo()
    monkeypatch.setattr(pf, "MAX_INFLATED_BYTES", 1000)
    assert pf.load_predictor(model).features == FEATURES
    # too many members (3 per tree, 2 per predictor and schema.json: 23 here)
    monkeypatch.setattr(pf, "MAX_MEMBERS", 22)
    with pytest.raises(
        FormatError, match=r"model\.skops: the zip holds 23 members, more than a model has \(22"
    ):
        pf.load_predictor(model)
    monkeypatch.setattr(pf, "MAX_MEMBERS", 23)
    assert pf.load_predictor(model).features == FEATURES


@pytest.mark.parametrize("shape", ["(100000000,)", "(10000000000000,)"])
def test_npy_header_claiming_a_huge_array_is_refused(model, tmp_path, shape):
    """A tree's .npy member whose header claims 10^8 or 10^13 nodes (6.4 GB, 640 TB) for the
    few KB it holds: refused at once (numpy stops at the member's end), not allocated."""
    import time

    name = _tree_node(_schema(model), 0)["nodes"]["file"]
    bad = tmp_path / "npy.skops"
    with zipfile.ZipFile(model) as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == name:
                n = int.from_bytes(data[8:10], "little")  # npy 1.0: magic, version, header length
                header = data[10 : 10 + n].decode("latin1")
                start, end = (
                    header.index("'shape': (") + len("'shape': "),
                    header.index(")", header.index("'shape'")),
                )
                header = (header[:start] + shape + header[end + 1 :]).rstrip().ljust(n - 1) + "\n"
                assert len(header) == n
                data = data[:10] + header.encode("latin1") + data[10 + n :]
            zout.writestr(info.filename, data)
    t0 = time.monotonic()
    with pytest.raises(FormatError, match=r"npy\.skops: corrupt model file"):
        pf.load_predictor(bad)
    assert time.monotonic() - t0 < 10


def test_caps_are_generous_for_a_real_model(tmp_path):
    """A 100-tree model per set, deflated at the highest level, passes the ratio and member caps."""
    models, _ = train_quality_models(_dataset(np.random.default_rng(1), n=600), n_estimators=100, n_repeats=1)
    path = pf.save_predictor(models, tmp_path / "model.skops", {})
    packed = _rewrite(path, tmp_path / "packed.skops", compression=zipfile.ZIP_DEFLATED)
    with zipfile.ZipFile(packed) as z:
        infos = z.infolist()
    ratio = max(i.file_size / i.compress_size for i in infos)
    assert len(infos) == 3 * 200 + 2 * 2 + 1 and 10 < ratio < pf.MAX_MEMBER_RATIO / 2
    assert pf.load_predictor(packed).features == FEATURES


# -- through the command line, in a subprocess (a crash shows as a negative return code) -----


def _stats(tmp_path):
    """A 10 m x 10 m x 2 m statistics grid of 1 m cells (random but plausible values)."""
    rng = np.random.default_rng(2)
    shape = (10, 10, 2)
    n_obs = rng.integers(1, 40, shape)
    r_min = rng.uniform(0.5, 15, shape)
    sum_u = rng.normal(0, 1, shape + (3,))
    sum_u *= (n_obs * 0.5 / np.linalg.norm(sum_u, axis=-1))[..., None]
    g = StatsGrid.from_arrays(
        1.0,
        (0, 0, 0),
        n_obs,
        r_min,
        r_min * n_obs * 1.5,
        r_min * 2,
        sum_u,
        rng.integers(0, 2**32, shape, dtype=np.uint64),
        np.zeros(shape, np.int32),
    )
    return save_stats_npz(g, tmp_path / "stats.npz", {"producer": "test"})


def _predict(model_path, stats, out):
    return subprocess.run(
        [sys.executable, "-m", "mapqual_cli.main", "-q", "predict-quality", "--model", str(model_path)]
        + ["--stats", str(stats), "-o", str(out), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_predict_quality_refuses_crafted_models_in_one_line(model, tmp_path, capsys):
    from cli_helpers import run_cli

    stats = _stats(tmp_path)
    code, _, err = run_cli(
        ["predict-quality", "--model", model, "--stats", stats, "-o", tmp_path / "ok"], capsys
    )
    assert code == 0, err  # the untampered model predicts from these stats (in-process: quicker)
    cases = {
        "feature.skops": lambda p: _tamper_nodes(model, p, _set("feature", 0, 10**9)),
        "children.skops": lambda p: _tamper_nodes(model, p, _set("left_child", 0, 10**6), k=2),
        "bomb.skops": lambda p: _write_padded(model, p, 8 << 20),
        "string.skops": lambda p: _redump(model, p, _put(_occ, "forest", "forest")),
    }
    for name, make in cases.items():
        bad = make(tmp_path / name)
        out = tmp_path / f"out_{name}"
        res = _predict(bad, stats, out)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.returncode == 1, (name, res.returncode, res.stderr)
        assert len(lines) == 1 and lines[0].startswith("mapqual: error: ") and name in lines[0], res.stderr
        assert "Traceback" not in res.stderr and not out.exists()


def test_plan_nbv_quality_refuses_a_crafted_model(model, tmp_path, capsys):
    from cli_helpers import run_cli

    from mapqual.core.base.grid import VoxelGrid, coord_to_key
    from mapqual.formats.products.grid_npz import save_grid_npz

    vals = np.full((100, 100, 20), 0.2, np.float32)  # 10 m x 10 m x 2 m of free space, one wall
    vals[70:72, 20:80, 0:15] = 0.9
    grid = save_grid_npz(
        VoxelGrid(vals, 0.1, coord_to_key(np.zeros(3), 0.1), "probability"), tmp_path / "map.npz"
    )
    args = [
        "plan-nbv",
        "--map",
        grid,
        "--stats",
        _stats(tmp_path),
        "--pose",
        "3",
        "3",
        "0",
        "--policy",
        "quality",
    ]
    code, _, err = run_cli([*args, "--model", model, "-o", tmp_path / "ok"], capsys)
    assert code == 0, err  # the untampered model plans on these inputs
    bad = _tamper_nodes(model, tmp_path / "feature.skops", _set("feature", 0, 10**9))
    res = subprocess.run(
        [sys.executable, "-m", "mapqual_cli.main", "-q", *map(str, args), "--model", str(bad)]
        + ["-o", str(tmp_path / "plan")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 1, (res.returncode, res.stderr)
    assert len(lines) == 1 and "feature.skops: group 'all' set 'occ' tree 0 node 0" in lines[0], res.stderr
    assert not (tmp_path / "plan").exists()
