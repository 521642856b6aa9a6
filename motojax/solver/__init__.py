"""The docking solver, one compiled program per (robot, static settings, field shape, batch
size), laid out as a pipeline:

    inputs.py      what the program takes and gives (Inputs, Static, Answer)
    objective.py   the one objective every stage scores with (MoTo terms, region, user terms)
    stages.py      the device stages, ``dock_one`` = ``dock_search`` (anneal -> polish ->
                   judge) then ``dock_drive`` (trajectory.py -> the final verdict), compiled
                   as two programs side by side; each stage under ``jax.named_scope``
    criteria.py    the verdict's criteria table (device verdict and host report)
    build.py       host preparation (checked inputs, search box, regions, cropped fields)
    batching.py    batches, passes, sharding, the compile cache, memory checks
    report.py      answers to DockingResults
    api.py         the entry points re-exported here

Everything that changes between problems without changing shapes (targets, starts, weights,
thresholds, the field's values) is traced, so a second solve of the same shapes does not
recompile.
"""

from motojax.solver.api import (
    Prepared,
    evaluate,
    free_start,
    prepare,
    search_box,
    solve,
    solve_batch,
    solve_sequence,
    verify,
)
from motojax.solver.batching import batch_bucket, compile_count
from motojax.solver.build import check_start, resolve_region, world_field
from motojax.solver.objective import coarsen_factor

__all__ = [
    "Prepared",
    "batch_bucket",
    "check_start",
    "coarsen_factor",
    "compile_count",
    "evaluate",
    "free_start",
    "prepare",
    "resolve_region",
    "search_box",
    "solve",
    "solve_batch",
    "solve_sequence",
    "verify",
    "world_field",
]
