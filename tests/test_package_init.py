"""fast_warp's package init maps the checkout's own kernels/, training/ and assets/."""

import shutil
import subprocess
import sys
from pathlib import Path

import fast_warp
import fast_warp.kernels
import fast_warp.training

ROOT = Path(fast_warp.__file__).resolve().parent.parent


def test_checkout_uses_its_own_kernels_and_training():
    # With an editable install of another checkout, its finder would supply these otherwise.
    for mod in (fast_warp.kernels, fast_warp.training):
        assert Path(mod.__file__).resolve().parent.parent == ROOT, mod.__file__


def _fake_install(tmp_path: Path, with_marker: bool) -> Path:
    site = tmp_path / "site"
    (site / "fast_warp").mkdir(parents=True)
    shutil.copy(ROOT / "fast_warp" / "__init__.py", site / "fast_warp" / "__init__.py")
    (site / "kernels").mkdir()
    (site / "kernels" / "__init__.py").write_text("")
    if with_marker:
        (site / "pyproject.toml").write_text('[project]\nname = "fast-warp"\n')
    return site


def _package_path(site: Path) -> list[str]:
    code = "import fast_warp; print('\\n'.join(fast_warp.__path__))"
    out = subprocess.run([sys.executable, "-c", code], cwd=site, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_foreign_top_level_kernels_is_never_mapped(tmp_path):
    site = _fake_install(tmp_path, with_marker=False)  # like site-packages with someone's ``kernels``
    assert _package_path(site) == [str(site / "fast_warp")]


def test_marked_checkout_is_mapped(tmp_path):
    site = _fake_install(tmp_path, with_marker=True)
    assert _package_path(site) == [str(site / "fast_warp"), str(site)]
