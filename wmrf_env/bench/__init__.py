"""``wmrf bench``: frozen scenario suites, controllers, metrics, backends and reports.

>>> from wmrf_env.bench import run_bench
>>> result = run_bench("smoke", ["classical"], seconds=1.0, out="/tmp/bench", workers=1,
...                    progress=False, plots=False)
>>> sorted(result["scenarios"])
['comm_delay', 'sensor_noise', 'train']
"""

from wmrf_env.bench.bench import run_bench
from wmrf_env.bench.suites import SUITES, get_suite, suite_hash

__all__ = ["SUITES", "get_suite", "run_bench", "suite_hash"]
