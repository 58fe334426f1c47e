"""The package's shared tables and paths: one status table (dichroma.status) for the codes,
their names and meanings, which the README's table repeats; the 0.2 module paths as aliases."""

import re
from pathlib import Path

from dichroma import FitStatus
from dichroma.status import MEANINGS

README = Path(__file__).resolve().parents[1] / "README.md"


def test_every_code_has_a_meaning():
    assert set(MEANINGS) == set(FitStatus)
    assert all(FitStatus(code).meaning for code in range(len(FitStatus)))


def test_the_readme_table_is_the_status_table():
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \| (.+) \|$", README.read_text(encoding="utf-8"), flags=re.M)
    assert [(int(c), n, m) for c, n, m in rows] == [(s.value, s.name, s.meaning) for s in FitStatus]


def test_the_kernels_use_the_table_codes():
    from dichroma.kernels import separation as li2007

    assert (li2007._OK, li2007._NOT_CONVERGED, li2007._INVALID, li2007._NO_LIT) == (0, 1, 7, 8)
    assert li2007._TOO_FEW == FitStatus.TOO_FEW_SAMPLES and li2007._NONNEGATIVE == FitStatus.NONNEGATIVE_SLOPE


def test_the_old_module_paths_still_import_with_a_warning():
    import importlib
    import sys

    import pytest

    for old, name in (("dichroma.synth", "curves"), ("dichroma.bounds", "cramer_rao")):
        sys.modules.pop(old, None)
        with pytest.warns(DeprecationWarning, match="moved to"):
            module = importlib.import_module(old)
        assert callable(getattr(module, name))


def test_the_kernel_choice_is_read_once_from_the_environment():
    import os
    import subprocess
    import sys

    code = "import warnings; warnings.simplefilter('always'); import dichroma; print(dichroma.config.backend())"
    for value, expected in (("numpy", "numpy"), ("compiled", "compiled"), ("Numpy", "compiled")):
        env = dict(os.environ, DICHROMA_KERNELS=value)
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        assert done.stdout.split()[-1] == expected
        assert ("is none of 'compiled', 'numpy'" in done.stderr) == (value == "Numpy")


def test_openmp_threads_wait_asleep_unless_the_environment_says_otherwise():
    """OMP_WAIT_POLICY is PASSIVE once dichroma is imported and Numba's OpenMP layer then runs
    under it; what the user set is kept; and where OpenMP already ran before the import, which
    then ignores the variable, dichroma leaves it unset rather than claim a policy."""
    import importlib.util
    import os
    import subprocess
    import sys

    started = "import dichroma.kernels.li2007 as k; k.start_threads(); "
    report = "import os, numba; print(os.environ.get('OMP_WAIT_POLICY', 'unset'), numba.threading_layer())"
    early = (
        "import numba, numpy as np\n@numba.njit(parallel=True)\ndef f(a):\n"
        "    for i in numba.prange(a.size): a[i] = i\nf(np.zeros(4))\n"
    )
    cases = (
        (None, "import dichroma; " + started + report, "PASSIVE"),
        ("ACTIVE", "import dichroma; " + started + report, "ACTIVE"),
        (None, early + "import dichroma\n" + report, "unset"),
    )
    for given, code, expected in cases:
        env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
        if given is not None:
            env["OMP_WAIT_POLICY"] = given
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        policy, layer = done.stdout.split()
        assert policy == expected
        if importlib.util.find_spec("tbb") is None:
            assert layer == "omp"  # the layer the policy is for


def test_the_kernels_context_restores_the_choice():
    import pytest

    from dichroma import InputError, config

    before = config.backend()
    with config.kernels("numpy"):
        assert config.backend() == "numpy" and not config.compiled()
        with pytest.raises(InputError, match="kernels must be one of"):
            with config.kernels("fortran"):
                pass
        assert config.backend() == "numpy"
    assert config.backend() == before


def test_a_measured_material_without_mitsuba_says_how_to_install_it(tmp_path, monkeypatch):
    import sys

    import pytest

    from dichroma import InputError
    from dichroma.synthetic.materials import material_curves

    path = tmp_path / "felt_rgb.bsdf"
    path.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # import mitsuba now raises ImportError
    with pytest.raises(InputError, match=r"needs Mitsuba 3: pip install 'dichroma\[measured\]'"):
        material_curves(path)
