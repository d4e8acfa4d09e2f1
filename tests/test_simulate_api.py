"""driveline_env.simulate is the CLI's simulation, returned as arrays."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

import driveline_env
from driveline_env import _core


def cli(driveline_bin: Path, *args: str) -> dict[str, np.ndarray]:
    out = subprocess.run([str(driveline_bin), "simulate", *args], check=True, capture_output=True, text=True).stdout
    header, *rows = out.strip().splitlines()
    data = np.array([[float(v) for v in r.split(",")] for r in rows])
    return {name: data[:, j] for j, name in enumerate(header.split(","))}


def test_matches_the_cli(driveline_bin: Path, tmp_path: Path) -> None:
    py = driveline_env.simulate(150.0, filter=(0.8, 3.0), duration=1.0, rate=200.0)
    sh = cli(driveline_bin, "--step", "150", "--filter", "0.8,3", "--duration", "1", "--rate", "200")
    assert list(py) == _core.COLUMNS == list(sh)
    for name in py:
        np.testing.assert_allclose(py[name], sh[name], rtol=1e-12, atol=1e-15)
    csv = tmp_path / "in.csv"
    csv.write_text("t,te\n0,40\n0.3,-20\n")
    a = driveline_env.simulate(input=csv, duration=0.6, linear=True)
    b = driveline_env.simulate(input=[[0.0, 40.0], [0.3, -20.0]], duration=0.6, linear=True)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_errors() -> None:
    with pytest.raises(ValueError, match="exactly one"):
        driveline_env.simulate()
    with pytest.raises(ValueError, match="Ks"):
        driveline_env.simulate(100.0, params={"Ks": -1.0})
    with pytest.raises(ValueError, match="duration"):
        driveline_env.simulate(100.0, duration=-1.0)
    with pytest.raises(ValueError, match="shape"):
        driveline_env.simulate(input=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="does not increase"):
        driveline_env.simulate(input=[[0.0, 1.0], [0.0, 2.0]])
    with pytest.raises(ValueError, match="ZETA|zeta|> 0"):
        driveline_env.simulate(100.0, filter=(0.0, 3.0))
    # NaN and infinity, which JSON cannot carry to the engine, name their argument (they were
    # "invalid JSON" errors); so do a malformed filter and a step that is not a number.
    nan, inf = float("nan"), float("inf")
    for kwargs, error, match in [
        ({"step": nan}, ValueError, "step must be finite, got nan"),
        ({"step": inf}, ValueError, "step must be finite, got inf"),
        ({"step": 100.0, "onset": nan}, ValueError, "onset must be finite"),
        ({"step": 100.0, "filter": (1.0, nan)}, ValueError, "filter omega_n must be finite"),
        ({"step": 100.0, "filter": (1.0,)}, ValueError, r"filter must be \(zeta, omega_n\)"),
        ({"step": 100.0, "ramp": inf}, ValueError, "ramp must be finite"),
        ({"step": "big"}, TypeError, "step must be a number, got str"),
        ({"input": [[0.0, 1.0], [0.1, nan]]}, ValueError, r"input: row 2 \(t, te\) = \(0.1, nan\) is not finite"),
        ({"step": 100.0, "params": {"Ks": nan}}, ValueError, "params: numbers must be finite"),
    ]:
        with pytest.raises(error, match=match):
            driveline_env.simulate(**kwargs)


def test_params_and_stub() -> None:
    p = driveline_env.params()
    assert p["Ks"] == 10000.0 and len(p) == 27
    # Overrides as a dict or its JSON; NaN (which JSON cannot carry) is named, not "invalid JSON".
    assert driveline_env.params({"Ks": 2e4})["Ks"] == driveline_env.params('{"Ks": 2e4}')["Ks"] == 2e4
    with pytest.raises(ValueError, match="params: numbers must be finite"):
        driveline_env.params({"Ks": float("nan")})
    with pytest.raises(ValueError, match="Ks"):
        driveline_env.params({"Ks": -1.0})
    specs = [
        driveline_env.task_spec("driveline_env/TipIn-v0", {"lag_tau": 0.1}),
        driveline_env.task_spec("TipIn-v0", '{"lag_tau": 0.1}'),
    ]
    assert [json.loads(s)["config"]["lag_tau"] for s in specs] == [0.1, 0.1]
    with pytest.raises(ValueError, match="lag_tau"):
        driveline_env.task_spec("TipIn-v0", {"lag_tau": float("inf")})
    # The JSON the low-level functions take: what json.dumps writes for NaN and ±inf is named.
    for text, token in [('{"Ks": NaN}', "NaN"), ('{"Ks": [1,\n -Infinity]}', "-Infinity")]:
        with pytest.raises(ValueError, match=f"params: {token} is not a JSON number .line [12], column"):
            _core.params(text)
    with pytest.raises(ValueError, match="config: Infinity is not a JSON number"):
        _core.BatchEnv("TipIn-v0", 1, None, json.dumps({"lag_tau": float("inf")}))
    with pytest.raises(ValueError, match="params: invalid JSON: expected value"):
        _core.params('{"Ks": x}')
    stub = (Path(driveline_env.__file__).parent / "_core.pyi").read_text()
    public = [n for n in dir(_core) if not n.startswith("_")]
    for name in public:
        assert name in stub, f"{name} missing from _core.pyi"
