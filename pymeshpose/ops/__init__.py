from pymeshpose.ops.procrustes import procrustes  # noqa: F401
