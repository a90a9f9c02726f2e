"""Shared helpers of the bin/bench_*.py scripts: machine and version info, median timing,
peak resident memory, the float32 matmul peak, memory read bandwidth, and replacing ONE "## <name>" section of
docs/benchmarks.md without touching the others.

Scripts that want XLA flags must call :func:`set_xla_flags` before anything imports jax.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Sequence, get_args

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS_MD = ROOT / "docs" / "benchmarks.md"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from egohmr_jax.config.sections import ConvImpl, KernelGrads, NormImpl  # noqa: E402  (imports no jax)

XNNPACK_FLAG = "--xla_cpu_use_xnnpack=true"
# The choices of the scripts' --encoder-conv / --encoder-norm: model.encoder_conv / encoder_norm.
ENCODER_CONVS = get_args(ConvImpl)
ENCODER_NORMS = get_args(NormImpl)
#: the choices of --denoiser-weight-grads: model.denoiser_weight_grads.
DENOISER_WEIGHT_GRADS = get_args(KernelGrads)


def set_xla_flags(*flags: str) -> str:
    """Append flags to XLA_FLAGS (must run before jax initialises its CPU backend)."""
    if "jax" in sys.modules and flags:
        raise RuntimeError("set_xla_flags: jax is already imported; flags set now may be ignored")
    current = os.environ.get("XLA_FLAGS", "").split()
    for flag in flags:
        if flag and flag not in current:
            current.append(flag)
    os.environ["XLA_FLAGS"] = " ".join(current)
    return os.environ["XLA_FLAGS"]


# ----------------------------------------------------------------------------- machine


# The instruction sets the matmul speeds depend on: a virtual machine's "model name" can be the
# same on CPUs with and without AMX (this project's machine was both on 2026-12-17).
MATMUL_ISA = ("avx512f", "avx512_bf16", "amx_bf16")


def cpu_name() -> str:
    """The CPU's model name, model number and which of MATMUL_ISA it has (from /proc/cpuinfo)."""
    fields = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if not line.strip():
                break  # the first processor's block is enough
            key, _, value = line.partition(":")
            fields[key.strip()] = value.strip()
    except OSError:
        pass
    if "model name" not in fields:
        return platform.processor() or "unknown CPU"
    flags = set(fields.get("flags", "").split())
    isa = ", ".join(name if name in flags else f"no {name}" for name in MATMUL_ISA)
    return f"{fields['model name']} (model {fields.get('model', '?')}; {isa})"


def load_average() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def versions(with_torch: bool = True) -> str:
    import jax
    import numpy as np

    parts = [f"python {platform.python_version()}", f"jax {jax.__version__}"]
    try:
        import flax

        parts.append(f"flax {flax.__version__}")
    except ImportError:
        pass
    if with_torch:
        import torch

        parts.append(f"torch {torch.__version__} ({torch.get_num_threads()} threads)")
    parts.append(f"numpy {np.__version__}")
    return ", ".join(parts)


def machine_line(load_start: float, load_end: float, with_torch: bool = True) -> str:
    date = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    flags = os.environ.get("XLA_FLAGS", "") or "(none)"
    own = os.environ.get("GLIBC_TUNABLES", "") or "(none)"
    workers = worker_environment().get("GLIBC_TUNABLES", "") or "(none)"
    tunables = own if own == workers else f"{own} (worker processes: {workers})"
    return (
        f"Machine: {cpu_name()}, {os.cpu_count()} cores (nproc), load average {load_start:.1f} at start / "
        f"{load_end:.1f} at end; {versions(with_torch)}; XLA_FLAGS {flags}; "
        f"GLIBC_TUNABLES {tunables}; {date}."
    )


def command_line() -> str:
    script = Path(sys.argv[0])
    try:
        script = script.resolve().relative_to(ROOT)
    except ValueError:
        pass
    return shlex.join(["python", str(script), *sys.argv[1:]])


# ----------------------------------------------------------------------------- timing


def time_calls(fn: Callable[[], object], steps: int, warmup: int = 1) -> dict:
    """Call ``fn`` (which must block until its result is ready) warmup + steps times.

    Returns {'first': seconds of the first call (compile + run when it is a fresh jit),
    'times': the timed wall seconds, 'median', 'cpu_median': the median process CPU seconds
    (steadier than wall time on a shared machine)}.
    """
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    first = None
    for i in range(max(warmup, 0)):
        start = time.perf_counter()
        fn()
        if i == 0:
            first = time.perf_counter() - start
    times, cpu = [], []
    for _ in range(steps):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return {
        "first": first if first is not None else times[0],
        "times": times,
        "median": statistics.median(times),
        "cpu_median": statistics.median(cpu),
    }


# ----------------------------------------------------------------------------- memory


def _status_kib(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


def reset_peak_rss() -> bool:
    """Reset the kernel's resident high-water mark of this process (Linux clear_refs 5).

    Returns False where that is not possible (then peak_rss_gb reports the process-wide peak).
    """
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def rss_gb() -> float:
    kib = _status_kib("VmRSS")
    return float("nan") if kib is None else kib / 2**20


def peak_rss_gb() -> float:
    """Peak resident memory (GiB) since the last reset_peak_rss, else since the start."""
    kib = _status_kib("VmHWM")
    if kib is None:
        import resource

        kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 2**20


# ----------------------------------------------------------------------------- FLOP peak


def matmul_peak_gflops(n: int = 2048, repeats: int = 5) -> dict:
    """Best-of-repeats float32 GFLOP/s of an n x n matmul in jax (jit) and torch."""
    import jax
    import jax.numpy as jnp

    out = {}
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    best = min(time_calls(lambda: jax.block_until_ready(f(a)), repeats, warmup=0)["times"])
    out["jax"] = 2 * n**3 / best / 1e9
    try:
        import torch

        t = torch.ones((n, n), dtype=torch.float32)
        torch.mm(t, t)
        best = min(time_calls(lambda: torch.mm(t, t), repeats, warmup=0)["times"])
        out["torch"] = 2 * n**3 / best / 1e9
    except ImportError:
        pass
    return out


def jax_flops(compiled) -> float | None:
    """FLOPs of a compiled jax computation from XLA's cost analysis (None if unavailable).

    XLA counts a while loop's body once, so a lax.scan over T steps is under-counted; the
    scripts report the torch FlopCounterMode count beside it for that reason.
    """
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - cost analysis is optional per backend
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost:
        return None
    flops = cost.get("flops")
    return float(flops) if flops is not None and flops > 0 else None


def torch_flops(fn: Callable[[], object]) -> float | None:
    """FLOPs torch dispatches while running fn (matmuls and convolutions, forward and backward)."""
    try:
        from torch.utils.flop_counter import FlopCounterMode
    except ImportError:
        return None
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return float(counter.get_total_flops())


# ----------------------------------------------------------------------------- memory bandwidth


def last_level_cache_bytes() -> int | None:
    """Size of CPU 0's largest cache (Linux sysfs), or None where unknown."""
    sizes = []
    for entry in Path("/sys/devices/system/cpu/cpu0/cache").glob("index*/size"):
        try:
            text = entry.read_text().strip().upper()
        except OSError:
            continue
        scale = {"K": 2**10, "M": 2**20, "G": 2**30}.get(text[-1:], 1)
        digits = text[:-1] if text[-1:] in "KMG" else text
        if digits.isdigit():
            sizes.append(int(digits) * scale)
    return max(sizes) if sizes else None


def read_bandwidth_gbs(nbytes: int, repeats: int = 5) -> dict:
    """Best-of-repeats read bandwidth (GB/s, 1e9 bytes) of summing a float32 array of ``nbytes``.

    Returns {'jax': jitted jnp.sum, 'numpy': np.sum, 'best': the larger, 'nbytes': the array
    size}. Summing reads every byte once and writes nothing, so it streams at the read rate;
    an array far larger than the last-level cache measures the memory's stream bandwidth, one
    that fits in it the cache-resident read rate.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    count = max(1, nbytes // 4)
    host = np.ones(count, np.float32)
    device = jnp.asarray(host)
    total = jax.jit(jnp.sum)
    jax.block_until_ready(total(device))
    host.sum()
    jax_best = min(time_calls(lambda: jax.block_until_ready(total(device)), repeats, warmup=0)["times"])
    numpy_best = min(time_calls(lambda: host.sum(), repeats, warmup=0)["times"])
    out = {"jax": 4 * count / jax_best / 1e9, "numpy": 4 * count / numpy_best / 1e9, "nbytes": 4 * count}
    out["best"] = max(out["jax"], out["numpy"])
    return out


# ----------------------------------------------------------------------------- markdown


def fmt(x: float | None, digits: int = 2) -> str:
    if x is None or x != x:
        return "n/a"
    return f"{x:.{digits}f}"


def table(header: Sequence[str], rows: Sequence[Sequence[object]], align: str | None = None) -> list[str]:
    """A markdown table; the first column left-aligned, the others right-aligned."""
    align = align or ("|---|" + "---:|" * (len(header) - 1))
    lines = ["| " + " | ".join(header) + " |", align]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def publish(name: str, body: str, write: bool) -> None:
    """Print the "## <name>" section and, when ``write``, put it into docs/benchmarks.md."""
    print(f"\n## {name}\n\n{body}")
    if write:
        write_section(name, body)
        print(f"wrote the '{name}' section of {BENCHMARKS_MD}")


def write_section(name: str, body: str, path: Path = BENCHMARKS_MD) -> Path:
    """Replace the "## <name>" section of ``path`` (up to the next "## " heading) by
    "## <name>" + body, or append it; every other section is kept byte for byte."""
    heading = f"## {name}"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    lines = text.splitlines()
    section = [heading, ""] + body.strip("\n").splitlines() + [""]
    start = next((i for i, line in enumerate(lines) if line.strip() == heading), None)
    if start is None:
        while lines and not lines[-1].strip():
            lines.pop()
        new = lines + [""] + section
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        new = lines[:start] + section + lines[end:]
    while new and not new[-1].strip():
        new.pop()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(new) + "\n")
    return path


def worker_environment(extra: dict | None = None) -> dict:
    """A worker's environment: this one plus ``extra``, with transparent huge pages for malloc
    where ``egohmr`` itself would set them (egohmr_jax.hugepages), for every framework alike."""
    from egohmr_jax.hugepages import hugepage_environment

    env = {**os.environ, **(extra or {})}
    return hugepage_environment(env) or env


def run_worker(script, name: str, argv, env: dict | None = None) -> dict:
    """Run ``script --worker name *argv`` in a fresh process (own XLA flags, own peak RSS) and
    return the JSON of its last 'RESULT {json}' stdout line; stderr passes through."""
    import json
    import subprocess

    cmd = [sys.executable, str(Path(script).resolve()), "--worker", name, *argv]
    proc = subprocess.run(cmd, env=worker_environment(env), stdout=subprocess.PIPE, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"worker {name} {' '.join(argv)} of {script} failed with exit code {proc.returncode}")
    return json.loads(lines[-1][len("RESULT "):])


def emit_result(result: dict) -> None:
    """The worker side of run_worker."""
    import json

    print("RESULT " + json.dumps(result), flush=True)
