"""The import rules of DESIGN.md, checked on the source: imports run one way."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
APP = {"lfcam", "lfio", "scenes", "recon", "capture", "calibrate", "sim_device", "optics"}

# package -> top-level packages of the application it must not import
FORBIDDEN = {
    "optics": APP - {"optics"},                      # the forward model imports nothing of the application
    "capture": {"sim_device", "recon", "calibrate", "lfcam"},   # real drivers never import the simulator
    "calibrate": {"recon", "sim_device", "lfcam"},
    "recon": {"calibrate", "capture", "sim_device", "lfcam"},
    "sim_device": {"recon", "calibrate"},
    "lfio": {"recon", "calibrate", "capture", "sim_device", "lfcam", "scenes"},   # the file formats read files only
    "scenes": APP - {"scenes", "lfio"},              # scenes render specs and read files through lfio
}


# The error root is lfio.errors and the version comes from the package metadata, so no layer below
# the command line imports anything of lfcam (not even lfcam.errors).
SHARED_LEAVES: set[str] = set()


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    modules = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules.add(node.module)
    return {m.split(".")[0] for m in modules - SHARED_LEAVES}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_run_one_way(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources in {package}/"
    bad = {f"{f.relative_to(ROOT)} imports {m}" for f in files for m in imported_packages(f) & FORBIDDEN[package]}
    assert not bad, "\n".join(sorted(bad))


def test_checker_sees_a_forbidden_import(tmp_path):
    p = tmp_path / "x.py"
    p.write_text("import os\nfrom sim_device.bench import Bench\nfrom lfcam.errors import UserError\n"
                 "from lfcam.cli import main\n")
    assert imported_packages(p) == {"os", "sim_device", "lfcam"}


def test_checker_sees_an_import_inside_a_function(tmp_path):
    """A lazy import (inside a function) counts: lfio may not render a scene on the side."""
    p = tmp_path / "x.py"
    p.write_text("def f():\n    from scenes import dead_leaves\n    import scenes.source\n    return dead_leaves\n")
    assert imported_packages(p) == {"scenes"}
    assert imported_packages(p) & FORBIDDEN["lfio"] == {"scenes"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_layer_imports_by_name_at_run_time(package):
    """importlib.import_module / __import__ would hide an import from the check above."""
    bad = [f"{f.relative_to(ROOT)}" for f in sorted((ROOT / package).rglob("*.py"))
           if any(isinstance(n, ast.Call) and getattr(n.func, "attr", getattr(n.func, "id", None))
                  in {"import_module", "__import__"} for n in ast.walk(ast.parse(f.read_text())))]
    assert not bad, bad


def test_every_error_derives_from_the_root():
    """One root for every error of the user's making: the CLI maps LfcamError to one line."""
    from capture.devices import CameraError, DeviceError, DeviceTimeout, LightError, StageError
    from lfcam.errors import UserError
    from lfio.calibration import CalibrationError
    from lfio.errors import LfcamError, SchemaError, StorageError
    from lfio.lightfield import LightFieldError
    from lfio.session import SessionError
    from recon.models import ModelError

    for cls in (UserError, SessionError, CalibrationError, LightFieldError, SchemaError, StorageError,
                DeviceError, DeviceTimeout, StageError, CameraError, LightError, ModelError):
        assert issubclass(cls, LfcamError), cls
    assert not issubclass(LfcamError, ValueError)      # the root is not a catch-all for bugs
