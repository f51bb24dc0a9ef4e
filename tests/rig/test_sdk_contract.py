"""Every SDK name the drivers use exists in the pinned real packages (a fake of our own idea of an SDK once hid a
call to a function the real package lacks), and the drivers use no name that is not listed."""

import ctypes
import re
from pathlib import Path

import pytest

from magvla_data.rig import sensapex_uMp, touch
from tests.stubs import load_libhd

DRIVERS = Path(touch.__file__).parent


def _module(name: str):
    import importlib

    if name.startswith("pyOpenHaptics"):
        load_libhd()  # the real package loads libHD.so at import
    return importlib.import_module(name)


@pytest.mark.parametrize(
    ("owner", "names"),
    [*touch.SDK_NAMES.items(), *sensapex_uMp.SDK_NAMES.items()],
)
def test_every_listed_name_exists_in_the_real_package(owner: str, names: tuple[str, ...]) -> None:
    if owner == "libHD":  # C functions reached through pyOpenHaptics' library handle (OpenHaptics' HD API)
        lib = _module("pyOpenHaptics.hd")._lib_hd
        missing = [n for n in names if not hasattr(lib, n)]
    else:
        module_name, _, cls = owner.partition(".") if owner.startswith("sensapex.") else (owner, "", "")
        target = _module(module_name)
        target = getattr(target, cls) if cls else target
        missing = [n for n in names if not hasattr(target, n)]
    assert not missing, f"{owner} lacks {missing}"


def test_pyopenhaptics_has_no_make_current_device() -> None:
    """The reason the servo loop reaches hdMakeCurrentDevice through the library handle."""
    hd = _module("pyOpenHaptics.hd")
    assert not hasattr(hd, "make_current_device") and isinstance(hd._lib_hd, ctypes.CDLL)


def _code(name: str) -> str:
    """A driver's source without its SDK_NAMES table."""
    return re.sub(r"SDK_NAMES = \{.*?\n\}", "", (DRIVERS / name).read_text(), flags=re.S)


def test_the_drivers_use_only_listed_names() -> None:
    source = _code("touch.py")
    used = set(re.findall(r"\bhd\.(\w+)", source)) | set(re.findall(r"\bself\._hd\.(\w+)", source))
    assert used <= set(touch.SDK_NAMES["pyOpenHaptics.hd"]), used - set(touch.SDK_NAMES["pyOpenHaptics.hd"])
    defines = set(re.findall(r"\bhd_define\.(\w+)", source)) | set(re.findall(r"\bself\._define\.(\w+)", source))
    assert defines <= set(touch.SDK_NAMES["pyOpenHaptics.hd_define"]), defines
    c_calls = set(re.findall(r"\b(?:self\._lib|lib)\.(hd\w+)", source))
    assert c_calls <= set(touch.SDK_NAMES["libHD"]), c_calls
    source = _code("sensapex_uMp.py")
    device_calls = set(re.findall(r"\bself\._dev\.(\w+)", source))
    assert device_calls <= set(sensapex_uMp.SDK_NAMES["sensapex.SensapexDevice"]), device_calls
    ump_calls = set(re.findall(r"\bump\.(\w+)", source)) | set(re.findall(r"\bself\._ump\.(\w+)", source))
    assert ump_calls <= set(sensapex_uMp.SDK_NAMES["sensapex.UMP"]), ump_calls
    module_names = set(re.findall(r"\bsensapex\.(\w+)", source)) | set(re.findall(r"\bself\._sensapex\.(\w+)", source))
    assert module_names <= set(sensapex_uMp.SDK_NAMES["sensapex"]), module_names


def test_a_magvla_process_started_by_a_test_loads_the_stand_in_libum(tmp_path) -> None:
    """The real libum broadcasts UDP to 169.254/16 when opened: tests (and what they start) load the stand-in."""
    import os
    import subprocess
    import sys

    code = (
        "from magvla_data.rig.sensapex_uMp import open_ump; import sensapex; open_ump('169.254.255.255', 0); "
        "print(sensapex.UMP._lib._name)"
    )
    root = Path(__file__).resolve().parents[2]
    env = {"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin", "MAGVLA_LIBUM": os.environ["MAGVLA_LIBUM"]}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == os.environ["MAGVLA_LIBUM"] and "magvla-stubs" in done.stdout
