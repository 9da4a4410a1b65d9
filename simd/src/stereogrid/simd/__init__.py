"""The SIMD fence: one switch between hand-written vector kernels and their portable twins, what the
compiler targets, and the llvmlite helpers every intrinsic kernel shares.

A service's hand-written kernel (a numba ``@intrinsic`` emitting LLVM vector code) always has a
plain ``@njit`` twin that gives the same values. Which one runs is chosen in one place:

- ``STEREOGRID_SIMD=off`` in the environment (or ``configure("off")``, which a node's ``simd``
  setting calls) makes every service take the portable twins;
- ``auto`` (the default) takes the vector kernels, each where the target has what it needs (the
  remap's two-source permutes need AVX-512F; the rest are generic LLVM vectors that any x86-64 or
  aarch64 target lowers).

``NUMBA_CPU_NAME`` (numba's own setting) names the CPU numba compiles for: ``haswell`` gives AVX2
code on an AVX-512 host, so that path can be tested and timed there. ``path()`` and ``cpu()`` say
what ran, for the benches' JSON. (numba alone would not: with a CPU name and no
``NUMBA_CPU_FEATURES`` it compiles for the name with the *host's* features, AVX-512 included;
importing this package gives a named CPU its own features. Import it before anything compiles.)

Kernels must be built as two distinct functions (numba caches compiled code per function; a flag
read inside one function's code generation would be cached under the first value it saw).
"""

from __future__ import annotations

import functools
import os
import platform


def _named_cpu_gets_its_own_features() -> None:
    """numba's JIT codegen passes the host's feature list whenever NUMBA_CPU_FEATURES is unset,
    whatever NUMBA_CPU_NAME names; an empty list makes LLVM take the named CPU's own. Set through
    the environment, so that numba's config reloads keep it (and child processes inherit it)."""
    name = os.environ.get("NUMBA_CPU_NAME", "").strip().lower()
    if name not in ("", "host") and os.environ.get("NUMBA_CPU_FEATURES") is None:
        os.environ["NUMBA_CPU_FEATURES"] = ""
        from numba.core import config

        config.reload_config()


_named_cpu_gets_its_own_features()

MODES = ("auto", "off")
ENV = "STEREOGRID_SIMD"

_mode: str | None = None


def _check_mode(mode: str, where: str) -> str:
    m = str(mode).strip().lower()
    if m not in MODES:
        raise ValueError(f"{where} is {mode!r}; expected one of {', '.join(MODES)}")
    return m


def mode() -> str:
    """The switch: "auto" (vector kernels where the target has them) or "off" (portable twins)."""
    global _mode
    if _mode is None:
        _mode = _check_mode(os.environ.get(ENV, "auto") or "auto", ENV)
    return _mode


def configure(value: str) -> str:
    """Set the switch for this process (a node's `simd` setting); returns the mode now in force."""
    global _mode
    _mode = _check_mode(value, "the simd setting")
    return _mode


def enabled() -> bool:
    """Whether the hand-written vector kernels run (the switch is not "off")."""
    return mode() != "off"


def is_x86() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64", "i686", "x86")


def is_arm() -> bool:
    return platform.machine().lower() in ("aarch64", "arm64")


# Features of the CPU names one is likely to give NUMBA_CPU_NAME (LLVM's names); a name not listed
# counts as the baseline of its architecture.
_AVX512_CPUS = {
    "skylake-avx512", "cascadelake", "cooperlake", "cannonlake", "icelake-client",
    "icelake-server", "tigerlake", "rocketlake", "sapphirerapids", "emeraldrapids",
    "graniterapids", "graniterapids-d", "diamondrapids", "znver4", "znver5", "x86-64-v4",
}  # fmt: skip
_AVX2_CPUS = {
    "haswell", "broadwell", "skylake", "alderlake", "raptorlake", "meteorlake", "arrowlake",
    "arrowlake-s", "lunarlake", "gracemont", "znver1", "znver2", "znver3", "x86-64-v3",
    "core-avx2",
}  # fmt: skip


def _numba_target() -> tuple[str, str]:
    from numba.core import config

    return (config.CPU_NAME or "host"), (config.CPU_FEATURES or "")


@functools.cache
def _host_features() -> frozenset[str]:
    try:
        import llvmlite.binding as llvm

        return frozenset(k for k, v in llvm.get_host_cpu_features().items() if v)
    except Exception:  # no feature list on this platform: assume the baseline
        return frozenset()


@functools.cache
def _target_features(name: str, extra: str) -> frozenset[str]:
    if name == "host":
        feats = set(_host_features())
    elif name in _AVX512_CPUS:
        feats = {"avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512dq"}
    elif name in _AVX2_CPUS:
        feats = {"avx", "avx2", "fma"}
    else:
        feats = set()
    for item in extra.split(","):
        item = item.strip()
        if item[:1] == "+":
            feats.add(item[1:])
        elif item[:1] == "-":
            feats.discard(item[1:])
    return frozenset(feats)


def target_features() -> frozenset[str]:
    """The CPU features numba compiles for (the host's, or those of NUMBA_CPU_NAME and
    NUMBA_CPU_FEATURES)."""
    return _target_features(*_numba_target())


def has_avx512() -> bool:
    """Whether numba's target has AVX-512F (the remap's two-source permutes need it)."""
    return is_x86() and "avx512f" in target_features()


def path() -> str:
    """What the vector kernels compile to here: "portable" (the switch is off), "avx512", "avx2",
    "sse" (older x86-64), "neon" (aarch64) or the machine's name."""
    if not enabled():
        return "portable"
    if is_x86():
        feats = target_features()
        if "avx512f" in feats:
            return "avx512"
        return "avx2" if "avx2" in feats else "sse"
    if is_arm():
        return "neon"
    return platform.machine().lower() or "unknown"


@functools.cache
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "cpu model"):
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.cache
def _host_cpu_name() -> str:
    try:
        import llvmlite.binding as llvm

        return llvm.get_host_cpu_name()
    except Exception:
        return "unknown"


def cpu() -> str:
    """The CPU the figures come from: its model, LLVM's name for it, and the target numba compiles
    for where that is another, e.g. "AMD EPYC (znver1)" or "Intel Xeon (skylake-avx512, target
    haswell)"."""
    name, extra = _numba_target()
    host = _host_cpu_name()
    target = "" if name in ("host", host) else f", target {name}"
    if extra:
        target += f" {extra}"
    return f"{_cpu_model()} ({host}{target})"


def describe() -> dict:
    """The fields every bench's JSON carries: {"simd": path(), "cpu": cpu()}."""
    return {"simd": path(), "cpu": cpu()}
