"""ViewAL's cross-view statistics on scenes with known geometry: a plane seen by shifted cameras."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from semal_plugin.geometry.projection import backproject_depth as backproject
from semal_plugin.geometry.projection import match_pixels, project
from semal_plugin.loop.view_stats import compute_view_stats

W, H, F, Z0 = 16, 12, 20.0, 4.0  # image size, focal length, plane depth (world z = Z0)
SHIFT = 2  # pixels: camera 1 sits at x = SHIFT * Z0 / F, so the plane moves by exactly 2 pixels
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])


def pose_at(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


POSES = np.stack([pose_at(0.0), pose_at(SHIFT * Z0 / F)])
KS = np.stack([K, K])
PLANE = np.full((H, W), Z0, dtype=np.float32)


def entropy(p):
    return float(-(p * np.log(p)).sum())


def test_projection_lands_at_the_analytic_pixel():
    X = backproject(torch.tensor(PLANE), torch.tensor(POSES[0]), torch.tensor(K))
    v, u = np.divmod(np.arange(H * W), W)
    # Pixel centre (u + 0.5) at depth Z0 lies at x = (u + 0.5 - cx) / F * Z0.
    assert np.allclose(X[:, 0].numpy(), (u + 0.5 - W / 2) / F * Z0)
    assert np.allclose(X[:, 2].numpy(), Z0)
    col, row, z = project(X, torch.tensor(POSES[1]), torch.tensor(K))
    assert np.array_equal(col.numpy(), u - SHIFT) and np.array_equal(row.numpy(), v)
    assert np.allclose(z.numpy(), Z0)
    src, tgt = match_pixels(PLANE, POSES[0], K, PLANE, POSES[1], K)
    us, vs = src % W, src // W
    assert np.array_equal(tgt, vs * W + us - SHIFT)
    assert set(us) == set(range(SHIFT, W))  # the first SHIFT columns leave the image


def test_projection_with_rotation_and_off_centre_principal_point():
    K2 = np.array([[30.0, 0, 7.3], [0, 25.0, 5.1], [0, 0, 1]])
    c, s = np.cos(0.3), np.sin(0.3)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [0.5, -0.2, 0.1]
    point = np.array([0.9, 0.4, 3.0])
    cam = T[:3, :3].T @ (point - T[:3, 3])
    x, y = K2[0, 0] * cam[0] / cam[2] + K2[0, 2], K2[1, 1] * cam[1] / cam[2] + K2[1, 2]
    col, row, z = project(torch.tensor(point[None]), torch.tensor(T), torch.tensor(K2))
    assert (col.item(), row.item()) == (np.floor(x), np.floor(y))
    assert np.isclose(z.item(), cam[2])


def test_occluder_is_rejected():
    depth1 = PLANE.copy()
    depth1[3:7, 4:9] = 1.5  # something in front of the plane, seen only by camera 1
    src, tgt = match_pixels(PLANE, POSES[0], K, depth1, POSES[1], K)
    tu, tv = tgt % W, tgt // W
    assert not np.any((tv >= 3) & (tv < 7) & (tu >= 4) & (tu < 9))
    # Everything else still matches: all pixels landing in-image minus the occluded block.
    assert len(src) == H * (W - SHIFT) - 4 * 5
    # Without it, the same pixels match.
    src_all, _ = match_pixels(PLANE, POSES[0], K, PLANE, POSES[1], K)
    assert len(src_all) == H * (W - SHIFT)


def test_invalid_depth_and_tolerance():
    depth0 = PLANE.copy()
    depth0[0, :] = 0.0  # no depth: never back-projected
    src, _ = match_pixels(depth0, POSES[0], K, PLANE, POSES[1], K)
    assert not np.any(src // W == 0)
    # A target surface 10 cm behind the plane: inside the default tolerance of 1.5 pixel
    # footprints (1.5 * Z0 / F = 30 cm), outside an absolute 2 cm with no footprint term.
    behind = PLANE + 0.1
    assert len(match_pixels(PLANE, POSES[0], K, behind, POSES[1], K)[0]) == H * (W - SHIFT)
    assert len(match_pixels(PLANE, POSES[0], K, behind, POSES[1], K, threshold=0.02, pixel_tolerance=0.0)[0]) == 0


def region_maps():
    """4 x 4-pixel blocks in frame 0 (ids 0..11); frame 1 holds frame 0's map shifted by SHIFT
    pixels (ids + 100), so each block of frame 0 lands exactly on its twin."""
    base = (np.arange(H)[:, None] // 4) * 4 + np.arange(W)[None, :] // 4
    m1 = np.full((H, W), -1)
    m1[:, : W - SHIFT] = base[:, SHIFT:] + 100
    return np.stack([base, m1])


def test_identical_probabilities_have_zero_divergence():
    p = np.array([0.6, 0.3, 0.1], dtype=np.float32)
    probs = np.broadcast_to(p, (2, H, W, 3)).copy()
    vs = compute_view_stats(probs, np.stack([PLANE, PLANE]), POSES, KS, region_maps())
    present = np.zeros(vs.view_entropy.shape, bool)
    present[np.unique(region_maps()[region_maps() >= 0])] = True
    assert np.allclose(vs.view_divergence[present], 0.0, atol=1e-5)
    assert np.allclose(vs.view_entropy[present], entropy(p.astype(np.float64)), atol=1e-5)


def test_two_views_known_entropy_and_divergence():
    p = np.array([0.7, 0.2, 0.1])
    q = np.array([0.1, 0.3, 0.6])
    probs = np.stack([np.broadcast_to(p, (H, W, 3)), np.broadcast_to(q, (H, W, 3))]).astype(np.float32)
    maps = region_maps()
    vs = compute_view_stats(probs, np.stack([PLANE, PLANE]), POSES, KS, maps)
    kl = lambda a, b: float((a * np.log(a / b)).sum())  # noqa: E731
    # Block 1 of frame 0 (columns 4..7) receives exactly one landing per pixel, from frame 1.
    assert np.isclose(vs.view_entropy[1], entropy((p + q) / 2), atol=1e-5)
    assert np.isclose(vs.view_divergence[1], 0.5 * kl(p, q), atol=1e-5)
    # Its twin in frame 1 receives one landing from frame 0 per pixel as well.
    assert np.isclose(vs.view_divergence[101], 0.5 * kl(q, p), atol=1e-5)
    # Block 0 of frame 0 (columns 0..3): columns 0, 1 have no partner, 2, 3 receive one each.
    assert np.isclose(vs.view_divergence[0], 0.5 * 0.5 * kl(p, q), atol=1e-5)


def test_overlap_of_a_region_with_its_shifted_projection_is_one():
    probs = np.full((2, H, W, 3), 1 / 3, dtype=np.float32)
    maps = region_maps()
    vs = compute_view_stats(probs, np.stack([PLANE, PLANE]), POSES, KS, maps)
    ov = vs.overlap
    assert sp.issparse(ov) and ov.format == "csr" and ov.shape == (112, 112)
    assert np.all(ov.diagonal() == 0)
    for a in (1, 2, 5, 6, 9, 10):  # blocks of frame 0 whose projection stays in the image
        assert np.isclose(ov[a, a + 100], 1.0)
        assert np.isclose(ov[a].sum(), 1.0)
    assert np.isclose(ov[0, 100], 0.5)  # half of block 0 projects out of the image
    # Frame 1 -> frame 0: each region of frame 1 lands on its twin (100 keeps only 2 columns).
    assert np.isclose(ov[100, 0], 1.0)
    assert np.isclose(ov[101, 1], 1.0)


def test_overlap_respects_occlusion_and_region_count():
    probs = np.full((2, H, W, 3), 1 / 3, dtype=np.float32)
    depth1 = PLANE.copy()
    depth1[:, 2:4] = 1.0  # occluder over the first two columns of block 100 (frame 1)
    vs = compute_view_stats(probs, np.stack([PLANE, depth1]), POSES, KS, region_maps(), num_regions=200)
    assert vs.overlap.shape == (200, 200) and vs.view_entropy.shape == (200,)
    # Block 1 of frame 0 lands on columns 2..5 of frame 1: half of it behind the occluder.
    assert np.isclose(vs.overlap[1, 101], 0.5)


def test_runs_on_torch_tensors():
    probs = torch.full((2, H, W, 3), 1 / 3)
    vs = compute_view_stats(
        probs, torch.tensor(np.stack([PLANE, PLANE])), torch.tensor(POSES), torch.tensor(KS),
        torch.tensor(region_maps()),
    )
    assert np.isclose(vs.overlap[1, 101], 1.0)


def test_shape_mismatch_is_a_clear_error():
    probs = np.full((2, H, W, 3), 1 / 3, dtype=np.float32)
    with pytest.raises(ValueError, match="region_maps"):
        compute_view_stats(probs, np.stack([PLANE, PLANE]), POSES, KS, region_maps()[:, :, :-1])
