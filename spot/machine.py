"""Where and from which code a run trained: the suite's commit and the machine's description,
recorded by runs, zoo manifests and benchmarks and read back by reports (which need not import
the trainer for it)."""
from __future__ import annotations

import contextlib
import platform
import subprocess
from pathlib import Path


def git_commit() -> str | None:
    """The suite's commit, with ``-dirty`` when its code has uncommitted changes (results
    committed under runs/ and reports/ do not count: they change while a grid runs)."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root,
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":!runs", ":!reports"],
                               cwd=root, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("-dirty" if dirty.strip() else "")


# The commit of the code this process runs: taken when the trainer is imported, because a
# long-lived worker keeps the code it loaded while the checkout moves on under it.
LOADED_COMMIT = git_commit()


def machine() -> dict:
    """What a run records of where it trained. The CPU matters: torch picks its kernels by the
    CPU's vector instructions (``cpu_capability``), so the same code and seed can round floats
    differently on an AVX2 and an AVX-512 machine, and a long training run then drifts apart."""
    import torch

    return {"platform": platform.platform(), "processor": processor(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "python": platform.python_version(), "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def timing_context(device: str) -> dict:
    """What a timing depends on: the device, torch's threads and build, the CPU and the kernels
    torch picked for it, the GPU, and the code's commit (`spot bench`, measurement specs)."""
    import torch

    return {"device": device, "threads": torch.get_num_threads(), "torch": torch.__version__,
            "processor": processor(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cuda": torch.cuda.get_device_name(device) if device.startswith("cuda") else None,
            "commit": LOADED_COMMIT}


def cpu_label(machine: dict) -> str | None:
    """A recorded machine's CPU as "model (capability)", None when it was not recorded."""
    if not machine.get("processor"):
        return None
    capability = machine.get("cpu_capability")
    return machine["processor"] + (f" ({capability})" if capability else "")


def processor() -> str | None:
    """The CPU's model name (``platform.processor()`` is empty on Linux: /proc/cpuinfo)."""
    name = platform.processor()
    if not name:
        with contextlib.suppress(OSError):
            name = next((line.split(":", 1)[1].strip() for line in
                         Path("/proc/cpuinfo").read_text().splitlines()
                         if line.startswith("model name")), "")
    return name or None
