"""GLB files that open everywhere: `csglab fit`'s mesh.glb and the playground's export pass the Khronos
glTF validator with 0 errors and 0 warnings.

The validator is the npm package ``gltf-validator``, installed by ``make gltf-validator`` into
``.venv/node`` (``.ci/run`` does it where npm exists), or found in ``$CSGLAB_GLTF_VALIDATOR`` (a folder
holding ``node_modules/gltf-validator``). Tests download nothing: without Node.js or the validator they
skip and say so.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from csglab.cli import main
from csglab.playground import Playground, Setting

ROOT = Path(__file__).resolve().parent.parent
VALIDATE_JS = """
const fs = require('fs');
const validator = require('gltf-validator');
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])), {maxIssues: 50})
  .then(r => console.log(JSON.stringify(r.issues)))
  .catch(e => { console.error(String(e)); process.exit(3); });
"""


def _validator_dir() -> Path | None:
    for folder in (os.environ.get("CSGLAB_GLTF_VALIDATOR"), ROOT / ".venv" / "node"):
        if folder and (Path(folder) / "node_modules" / "gltf-validator" / "package.json").is_file():
            return Path(folder)
    return None


def validate(path: Path) -> dict:
    """The validator's ``issues`` (numErrors, numWarnings, messages, …) for the file at ``path``."""
    node, folder = shutil.which("node"), _validator_dir()
    if node is None:
        pytest.skip("no Node.js (node) on the PATH: the glTF validator needs it")
    if folder is None:
        pytest.skip("gltf-validator is not installed: run `make gltf-validator` (needs npm)")
    out = subprocess.run([node, "-e", VALIDATE_JS, str(path)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "NODE_PATH": str(folder / "node_modules")})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _assert_clean(path: Path) -> None:
    issues = validate(path)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]


def test_validator_finds_a_broken_glb(tmp_path):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00" + (20).to_bytes(4, "little") + b"\x00" * 8)
    assert validate(bad)["numErrors"] > 0


def test_fit_glb_is_valid(tmp_path):
    out = tmp_path / "fit"
    assert main(["fit", "--sample", "room_000", "--k-total", "4", "--k-neg", "1", "--steps", "20",
                 "--size", "60x80", "--n-free", "5000", "--mesh-resolution", "32", "--quiet",
                 "--out", str(out)]) == 0
    _assert_clean(out / "mesh.glb")


def test_playground_export_is_valid(tmp_path):
    pg = Playground(size=(60, 80), n_free=5000, mesh_resolution=32, include_real=False)
    view = pg.fit(Setting("room_000", 4, 1, 6, 20, 0))
    _assert_clean(pg.export_glb(view, tmp_path))
