"""Camera geometry in one place: rays (numpy and torch), back-projection, Open3D point clouds and
centroids, cross-view projection (ViewAL)."""
