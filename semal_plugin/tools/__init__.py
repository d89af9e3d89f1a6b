"""Tools around a run: export of a round's selection, the Open3D viewer, scene info, benchmarks."""
