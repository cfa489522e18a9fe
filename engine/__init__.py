"""The ocean and the search: current, obstacles, kinematics, evaluator, reference planner,
B-splines, DE and the batched Taichi fitness."""

import os as _os

# Taichi prints a banner on import; the planner's own output says what ran
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
