"""Neural fields from Python: a field file loads as the mass-orthonormal basis of the span of
its functions (checked against the network evaluated in numpy), a Sim runs on it, and training
works where the package has the `train` feature (and says how to get it where not)."""

import json
import pathlib
import shutil

import numpy as np
import pytest

import romflex

from test_api import bar

REPO = pathlib.Path(__file__).resolve().parents[2]


def random_field(path, k=3, width=16, seed=0):
    """An ELU MLP 3 → width → width → 3k with random weights, in romflex's field format."""
    rng = np.random.default_rng(seed)
    sizes = [3, width, width, 3 * k]
    layers = [
        dict(inputs=a, outputs=b, weight=(rng.normal(size=a * b) / np.sqrt(a)).astype(np.float32).tolist(),
             bias=(0.1 * rng.normal(size=b)).astype(np.float32).tolist())
        for a, b in zip(sizes[:-1], sizes[1:])
    ]
    field = dict(k=k, activation=dict(kind="elu"), center=[0.5, 0.1, 0.1], scale=2.0, layers=layers)
    path.write_text(json.dumps(field))
    return field


def evaluate(field, X):
    """The field in numpy: rows 3p + c, columns i (component c·k + i of the output)."""
    h = (X - np.array(field["center"])) * field["scale"]
    for l, layer in enumerate(field["layers"]):
        w = np.array(layer["weight"], dtype=np.float32).astype(np.float64).reshape(layer["inputs"], layer["outputs"])
        h = h @ w + np.array(layer["bias"], dtype=np.float32).astype(np.float64)
        if l < len(field["layers"]) - 1:
            h = np.where(h > 0, h, np.expm1(h))
    k = field["k"]
    return h.reshape(len(X), 3, k).reshape(3 * len(X), k)


def lumped_mass(V, T, density=1.0):
    m = np.zeros(len(V))
    for t in T:
        a, b, c, d = V[t]
        vol = abs(np.dot(np.cross(b - a, c - a), d - a)) / 6.0
        m[t] += density * vol / 4.0
    return np.repeat(m, 3)


def test_a_field_file_loads_as_the_span_of_its_functions(tmp_path):
    V, T = bar()
    field = random_field(tmp_path / "field.json")
    B = romflex.load_field(tmp_path / "field.json", V, T)
    M = lumped_mass(V, T)
    assert B.shape == (3 * len(V), 3)
    assert np.abs(B.T @ (M[:, None] * B) - np.eye(3)).max() < 1e-10
    G = evaluate(field, V)
    residual = G - B @ (B.T @ (M[:, None] * G))
    assert np.linalg.norm(residual) < 1e-9 * np.linalg.norm(G)
    sim = romflex.Sim(V, T, kind="neural", model=tmp_path / "field.json", clusters=10,
                      gravity=(0.0, 0.0, -9.8))
    assert sim.dim == 3
    for _ in range(5):
        sim.step()
    assert np.all(np.isfinite(sim.positions()))
    with pytest.raises(ValueError, match="model"):
        romflex.Sim(V, T, kind="neural", clusters=10)


def test_training_from_python(tmp_path):
    if not romflex.HAS_TRAIN:
        with pytest.raises(NotImplementedError, match="--features train"):
            romflex.train(tmp_path / "none.toml")
        pytest.skip("built without the `train` feature")
    src = REPO / "data" / "neural"
    for f in src.glob("*.toml"):
        shutil.copy(f, tmp_path / f.name)
    cfg = (tmp_path / "train_bar.toml").read_text().replace("epochs = 3000", "epochs = 60")
    (tmp_path / "train_bar.toml").write_text(cfg)
    report = romflex.train(tmp_path / "train_bar.toml")
    assert report["epochs_run"] == 60 and report["final_loss"] < report["first_loss"]
    model = pathlib.Path(report["model"])
    assert model.exists()
    V, T = bar((12, 2, 2))
    B = romflex.load_field(model, V, T)
    assert B.shape[1] == 8
