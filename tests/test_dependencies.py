"""Every third-party module the product packages import is declared in pyproject.toml's dependencies."""
import ast
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lfcam", "lfio", "scenes", "recon", "capture", "calibrate", "sim_device", "optics")

# import name -> distribution name, where the two differ
DISTRIBUTION = {"cv2": "opencv-contrib-python-headless", "PIL": "pillow", "serial": "pyserial", "hid": "hidapi",
                "skimage": "scikit-image"}


def third_party_imports(files) -> dict[str, set[str]]:
    """``{top-level module: files that import it}`` for the modules outside the standard library and the app."""
    found: dict[str, set[str]] = {}
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in PACKAGES:
                    found.setdefault(top, set()).add(str(f.relative_to(ROOT) if f.is_relative_to(ROOT) else f))
    return found


def declared() -> set[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return {re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0].lower() for d in deps}


def test_every_imported_module_is_a_declared_dependency():
    files = [f for p in PACKAGES for f in sorted((ROOT / p).rglob("*.py"))]
    found = third_party_imports(files)
    assert {"numpy", "torch", "cv2"} <= set(found)                  # the scan sees the imports at all
    have = declared()
    missing = {f"{DISTRIBUTION.get(m, m)} (imported as {m} by {sorted(by)[0]})"
               for m, by in found.items() if DISTRIBUTION.get(m, m).lower() not in have}
    assert not missing, "\n".join(sorted(missing))


def test_the_scan_sees_a_third_party_import_and_nothing_else(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import os\nimport numpy as np\nfrom PIL import Image\nfrom lfio.session import Session\n"
                 "from . import sibling\n")
    assert set(third_party_imports([f])) == {"numpy", "PIL"}
