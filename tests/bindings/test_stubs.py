"""The type stub `python/warpcore/_native.pyi` matches the compiled module.

mypy's stubtest compares every name, signature and default of `warpcore._native` with the stub
(pyo3 gives each function a `__text_signature__`). The `kitti` submodule is a class in the stub
(see the allowlist), so its functions are compared here: same names, same parameters in the
same order, the same ones with defaults.
"""

from __future__ import annotations

import ast
import inspect
import subprocess
import sys
from pathlib import Path

import warpcore._native as native

HERE = Path(__file__).parent
STUB = Path(native.__file__).with_name("_native.pyi")


def test_stubtest_finds_no_difference():
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "mypy.stubtest",
            "warpcore._native",
            "--allowlist",
            str(HERE / "stubtest_allowlist.txt"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout + res.stderr


def _stub_kitti_functions() -> dict[str, ast.FunctionDef]:
    tree = ast.parse(STUB.read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "kitti"]
    return {n.name: n for n in cls.body if isinstance(n, ast.FunctionDef)}


def test_kitti_submodule_signatures_match_the_stub():
    stub = _stub_kitti_functions()
    runtime = {n for n in dir(native.kitti) if callable(getattr(native.kitti, n)) and not n.startswith("_")}
    runtime -= {"KittiEvalError"}
    assert set(stub) == runtime, f"stub only: {set(stub) - runtime}, runtime only: {runtime - set(stub)}"
    for name, fn in stub.items():
        params = fn.args.args
        n_defaults = len(fn.args.defaults)
        want = [(a.arg, i >= len(params) - n_defaults) for i, a in enumerate(params)]
        sig = inspect.signature(getattr(native.kitti, name))
        got = [(p.name, p.default is not inspect.Parameter.empty) for p in sig.parameters.values()]
        assert got == want, f"kitti.{name}: runtime {got} vs stub {want}"
