"""The package-dir mapping: a built wheel installs semal_plugin.adapters / .strategies / .cli, with entry points."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_layout_and_imports(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
    )
    wheel = next(tmp_path.glob("semal_plugin-*.whl"))
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        assert "semal_plugin/adapters/__init__.py" in names
        assert "semal_plugin/strategies/base.py" in names
        assert "semal_plugin/cli/main.py" in names
        assert not any(n.startswith(("cli/", "adapters/", "strategies/", "tests/")) for n in names)
        ep = z.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
        z.extractall(tmp_path / "site")
    assert "semal-plugin = semal_plugin.cli.main:main" in ep
    assert "maxmin = semal_plugin.strategies.maxmin:MaxMinStrategy" in ep
    assert "semal-data = semal_plugin.integrations.nerfstudio.dataparser:semal_data" in ep  # for nerfstudio (the [nerfstudio] extra)
    # Import from the unpacked wheel in a fresh interpreter, with the editable install's finder removed.
    code = (
        "import sys; sys.meta_path[:] = [f for f in sys.meta_path if '__editable__' not in getattr(f, '__module__', '')];"
        "import semal_plugin.adapters, semal_plugin.strategies.base, semal_plugin.cli.main, semal_plugin.field;"
        "print(semal_plugin.adapters.__file__); print(semal_plugin.cli.main.__file__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path, env={"PYTHONPATH": str(tmp_path / "site"), "PATH": ""}
    ).stdout.split()
    assert all(p.startswith(str(tmp_path / "site")) for p in out), out


def test_editable_install_maps_the_same_names():
    import semal_plugin.adapters
    import semal_plugin.cli.main
    import semal_plugin.strategies.base

    assert Path(semal_plugin.adapters.__file__).parent == ROOT / "adapters"
    assert Path(semal_plugin.strategies.base.__file__).parent == ROOT / "strategies"
    assert Path(semal_plugin.cli.main.__file__).parent == ROOT / "cli"
