"""scripts/bench.py: every registered bench imports, and one that does not stops the run loudly."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))

import bench  # noqa: E402


def test_every_registered_bench_imports():
    fns = bench.resolve_benches(bench.STAGES)
    assert len(fns) == len(bench.STAGES) and all(callable(f) for f in fns)


def test_a_bench_that_cannot_be_imported_is_an_error_naming_it():
    with pytest.raises(bench.BenchRegistryError, match=r"systems\.no_such_stage\.bench_x: ModuleNotFoundError"):
        bench.resolve_benches([("systems.no_such_stage", "bench_x"), bench.STAGES[0]])
    with pytest.raises(bench.BenchRegistryError, match=r"bench_no_such_function: AttributeError"):
        bench.resolve_benches([(bench.__name__, "bench_no_such_function")])


def test_bench_script_exits_2_on_an_unknown_registration(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(f"import sys; sys.path.insert(0, {str(REPO / 'scripts')!r}); sys.path.insert(0, {str(REPO)!r})\n"
                     "import bench\n"
                     "bench.STAGES.append(('systems.no_such_stage', 'bench_x'))\n"
                     "sys.exit(bench.main(['--only', 'no_such_stage']))\n")
    proc = subprocess.run([sys.executable, str(probe)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "systems.no_such_stage.bench_x" in proc.stderr and "Traceback" not in proc.stderr
