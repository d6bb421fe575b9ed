"""Reference logs for tests/test_layout.py, computed with the code on PYTHONPATH (main before the layout)."""
import sys
import numpy as np
from rfc.experiments import paper_config, with_changes
from rfc.setup import build
from rfc.simulation import simulate

# adaptation.rate_conditioning and jacobian_ceiling (added after the reference, on by default) are off: the layout's
# logs are compared with the old code's, which had neither (tests/test_fault_law.py tests them)
_PLAIN = {"rate_conditioning": False, "jacobian_ceiling": 0.0}
CASES = {
    "paper": {"sim": {"log_every": 25}, "adaptation": _PLAIN},
    "faults": {"sim": {"log_every": 25, "seed": 3}, "adaptation": _PLAIN,
               "camera": {"sensor": {"noise_std": 0.001, "latency_s": 0.01, "dropout_p": 0.2, "dropout_burst_s": 0.02,
                                     "occluders": [[-0.5, -0.5, 0.5, 0.5, 2.0, 2.5]], "velocity": "filtered"}},
               "controller": {"latency_s": 0.01, "hold_s": "auto"}},
}
out = {}
for name, ch in CASES.items():
    cfg = with_changes(paper_config(), ch)
    res = simulate(build(cfg), duration=float(sys.argv[2]) if len(sys.argv) > 2 else 4.0)
    for k, v in res.log.items():
        out[f"{name}/{k}"] = v
np.savez_compressed(sys.argv[1], **out)
print(len(out), "arrays")
