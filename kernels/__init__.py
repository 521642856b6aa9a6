"""motojax kernels: the hot path as pure, batched, jit-able array functions.

Nothing here jits, touches files or holds state; callers in ``motojax`` place ``jit``/``vmap``.
"""
