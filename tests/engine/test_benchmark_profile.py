"""The benchmark's per-step profile runs against today's FMU classes and accounts for every part."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_SCRIPT = """
import json, sys
sys.path.insert(0, sys.argv[1])
import run
from pathlib import Path
p = run.profile(Path(sys.argv[2]), 0.01, 0.5)
print(json.dumps(p))
"""


def test_profile_times_every_fmu_class_and_its_maths(fmu_dir):
    # a process of its own: the profile wraps the FMU classes' methods for the rest of its process
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(ROOT / "benchmarks"), str(fmu_dir)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    p = json.loads(r.stdout.splitlines()[-1])
    steps = p["steps"]
    assert steps == 50
    for model in ("HfvPlant", "GndscController", "VelocityPid"):
        # every FMU's callbacks and maths were timed, at least once a step
        assert p["calls"][str(("fmu", model))] >= steps, model
        assert p["calls"][str(("maths", model))] >= steps, model
    rows = dict(p["rows"])
    total = rows.pop("total (a), per step")
    # the parts are a partition of the total, by construction of the nested timers
    assert abs(sum(rows.values()) - total) <= 1e-9 * total
    assert all(v >= 0.0 for k, v in rows.items() if "maths" in k)
