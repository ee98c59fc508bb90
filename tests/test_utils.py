import math
import subprocess
import sys

import pytest
import torch

from vmtorch.utils import CheckpointError, load_checkpoint, save_checkpoint, write_metrics


def test_checkpoint_round_trip_and_kind_check(tmp_path):
    sd = {"w": torch.randn(3, 2)}
    p = save_checkpoint(tmp_path / "a.pt", "seds", sd, config={"k": 3}, version=2)
    ck = load_checkpoint(p, kind="seds", version=2)
    assert torch.equal(ck["state_dict"]["w"], sd["w"])
    assert ck["config"] == {"k": 3}
    with pytest.raises(CheckpointError, match="expected 'gmm'"):
        load_checkpoint(p, kind="gmm")
    with pytest.raises(CheckpointError, match="expected version 1"):
        load_checkpoint(p, kind="seds", version=1)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_metrics_reject_nan_and_bad_keys(tmp_path):
    write_metrics(tmp_path, {"error_m_median": 0.1})
    with pytest.raises(ValueError, match="not finite"):
        write_metrics(tmp_path, {"error_m_median": math.nan})
    with pytest.raises(ValueError, match="snake_case"):
        write_metrics(tmp_path, {"ErrorM": 1.0})


def test_checkpoint_config_holds_numpy_values_as_plain_python(tmp_path):
    import numpy as np
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"q": [1.0, 2.0], "n": 3})
    p = save_checkpoint(tmp_path / "b.pt", "seds", {}, config={"cfg": cfg, "arr": np.arange(3.0), "one": np.float32(0.5),
                                                              "pair": (np.int64(2), "x")})
    ck = load_checkpoint(p, kind="seds")  # weights_only load: fails if anything non-plain were stored
    assert ck["config"] == {"cfg": {"q": [1.0, 2.0], "n": 3}, "arr": [0.0, 1.0, 2.0], "one": 0.5, "pair": [2, "x"]}
    assert type(ck["config"]["one"]) is float and type(ck["config"]["pair"][0]) is int


_ALLOC_PROBE = """
import resource, sys
import numpy as np
if sys.argv[1] == "fixed":
    from vmtorch.utils.timing import fix_heap_allocator
    assert fix_heap_allocator()
for _ in range(3):
    np.ones(6_000_000)  # 48 MB: above glibc's dynamic mmap threshold (at most 32 MiB), so a fresh mmap each time
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    np.ones(6_000_000)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_fix_heap_allocator_stops_the_page_faults_of_large_buffers():
    """Each in a fresh process: 48 MB buffers allocated and freed again fault their pages in every time by default,
    and not at all (after the first) once the mmap threshold is fixed above them."""
    faults = {m: int(subprocess.run([sys.executable, "-c", _ALLOC_PROBE, m], check=True, capture_output=True,
                                    text=True).stdout) for m in ("plain", "fixed")}  # fmt: skip
    assert faults["plain"] > 1000, faults  # the probe sees the faults (else the check below proves nothing)
    assert faults["fixed"] < 0.02 * faults["plain"], faults


def test_fix_heap_allocator_checks_its_thresholds():
    from vmtorch.utils.timing import fix_heap_allocator

    for bad in ((0, 256), (64, -1), (4096, 256)):
        with pytest.raises(ValueError, match="threshold"):
            fix_heap_allocator(*bad)
