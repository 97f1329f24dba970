"""Per-test CPU time and XLA compilations, recorded when ``SCULPTJAX_TEST_PROFILE`` names a file.

Each test (setup, call and teardown together) gets one JSON line: its wall and CPU seconds
(user + sys of the pytest process, and of the subprocesses it waited for), the number of XLA
backend compilations and their seconds, the seconds spent tracing to jaxprs and lowering them to
StableHLO, and the compilations over one second by function name.
Under pytest-xdist each worker writes ``FILE.<worker id>``. ``python -m tests.compile_profile
FILE...`` sums the lines per module, slowest first, and lists the slowest tests: the CPU seconds
divided by the worker count estimate the suite's wall time on an otherwise idle machine."""

import json
import os
import resource
import sys
import time
from collections import defaultdict

import pytest

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
LOWER_EVENT = "/jax/core/compile/jaxpr_to_mlir_module_duration"


def _cpu_seconds() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


class CompileProfile:
    """A pytest plugin: one JSON line of cost per test (see the module docstring)."""

    def __init__(self, path: str):
        self.path = path
        self.compiles: list[tuple[str, float]] = []
        self.staging = {TRACE_EVENT: 0.0, LOWER_EVENT: 0.0}
        self.out = None

    def _listen(self, event: str, duration: float, **kwargs) -> None:
        if event == COMPILE_EVENT:
            self.compiles.append((str(kwargs.get("fun_name", "?")), float(duration)))
        elif event in self.staging:
            self.staging[event] += float(duration)

    def pytest_configure(self, config):
        import jax.monitoring

        worker = os.environ.get("PYTEST_XDIST_WORKER")
        path = f"{self.path}.{worker}" if worker else self.path
        self.out = open(path, "w", encoding="utf-8")
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def pytest_unconfigure(self, config):
        if self.out is not None:
            self.out.close()

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item, nextitem):
        self.compiles = []
        self.staging = dict.fromkeys(self.staging, 0.0)
        wall, (own, children) = time.perf_counter(), _cpu_seconds()
        yield
        own_after, children_after = _cpu_seconds()
        record = {
            "test": item.nodeid,
            "module": item.nodeid.split("::")[0],
            "wall": time.perf_counter() - wall,
            "cpu": own_after - own,
            "child_cpu": children_after - children,
            "compiles": len(self.compiles),
            "compile_s": sum(seconds for _, seconds in self.compiles),
            "trace_s": self.staging[TRACE_EVENT],
            "lower_s": self.staging[LOWER_EVENT],
            "big": sorted(((n, round(s, 2)) for n, s in self.compiles if s > 1.0), key=lambda x: -x[1]),
        }
        self.out.write(json.dumps(record) + "\n")
        self.out.flush()


def summarise(paths: list[str], top: int = 30) -> str:
    """Per-module totals (CPU incl. subprocesses, compile seconds and count) and the slowest tests."""
    records = [json.loads(line) for path in paths for line in open(path, encoding="utf-8")]
    modules = defaultdict(lambda: [0.0, 0.0, 0, 0.0, 0])
    for r in records:
        m = modules[r["module"]]
        m[0] += r["cpu"] + r["child_cpu"]
        m[1] += r["compile_s"]
        m[2] += r["compiles"]
        m[3] += r["wall"]
        m[4] += 1
    lines = [f"{'module':60s} {'tests':>5s} {'cpu_s':>8s} {'wall_s':>8s} {'comp_s':>8s} {'n_comp':>6s}"]
    for name, (cpu, comp, n, wall, count) in sorted(modules.items(), key=lambda kv: -kv[1][0]):
        lines.append(f"{name:60s} {count:5d} {cpu:8.1f} {wall:8.1f} {comp:8.1f} {n:6d}")
    total_cpu = sum(m[0] for m in modules.values())
    lines.append(f"total: {len(records)} tests, {total_cpu:.0f} CPU-s, "
                 f"{sum(m[3] for m in modules.values()):.0f} wall-s, "
                 f"{sum(m[1] for m in modules.values()):.0f} compile-s")
    lines.append("")
    for r in sorted(records, key=lambda r: -(r["cpu"] + r["child_cpu"]))[:top]:
        lines.append(f"{r['cpu'] + r['child_cpu']:7.1f} cpu {r['wall']:7.1f} wall {r['compiles']:4d} comp "
                     f"{r['compile_s']:6.1f}s  {r['test']}  {r['big'][:3]}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(summarise(sys.argv[1:]))
