"""The references themselves: the float64 checks reject wrong answers (a check that passes
everything would let every traversal bug through), and the oracle agrees with the float64
classification and with a third algorithm (Moller-Trumbore in float64)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rays_at, triangle_soup
from reference import (RefHits, brute_force_closest, check_float64, float64_hits, moller_trumbore,
                       triangle_normals)


@pytest.fixture(scope="module")
def soup():
    v, f = triangle_soup(300, seed=4)
    o, d = rays_at(v, 300, seed=5)
    return v, f, o, d, brute_force_closest(v, f, o, d)


def test_the_oracle_passes_and_agrees_with_moller_trumbore(soup):
    v, f, o, d, ref = soup
    check_float64(v, f, o, d, hits=RefHits(*ref), occluded=ref[1] >= 0)
    hit = np.flatnonzero(ref[1] >= 0)
    assert 50 < len(hit) < len(o)  # hits and misses both
    for i in hit[:60]:
        t, face = moller_trumbore(v, f, o[i], d[i])
        assert face == ref[1][i]
        assert abs(t - ref[0][i]) <= 1e-4 * max(1.0, abs(t))


def test_precomputed_normals_change_nothing(soup):
    v, f, o, d, _ = soup
    tri64 = v.astype(np.float64)[f]
    normals = triangle_normals(tri64)
    for i in range(0, len(o), 37):
        a, b = float64_hits(tri64, o[i], d[i]), float64_hits(tri64, o[i], d[i], normals)
        for k in ("clear_hit", "clear_miss", "t", "t_tol"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def _wrong(ref, i, face=None, t=None):
    t_, f_, u_, v_ = (x.copy() for x in ref)
    if face is not None:
        f_[i] = face
    if t is not None:
        t_[i] = t
    return RefHits(t_, f_, u_, v_)


def test_the_float64_check_rejects_wrong_answers(soup):
    v, f, o, d, ref = soup
    hit = np.flatnonzero(ref[1] >= 0)
    miss = np.flatnonzero(ref[1] < 0)
    tri64 = v.astype(np.float64)[f]
    # a ray whose face is clearly hit (rays aimed at vertices are not)
    i = next(int(k) for k in hit if float64_hits(tri64, o[k], d[k]).clear_hit[ref[1][k]])
    # a face the ray clearly misses
    far = int(np.flatnonzero(float64_hits(tri64, o[i], d[i]).clear_miss)[0])
    with pytest.raises(AssertionError, match="clearly misses"):
        check_float64(v, f, o, d, hits=_wrong(ref, i, face=far))
    # a miss reported for a ray that clearly hits
    with pytest.raises(AssertionError, match="a miss, but face"):
        check_float64(v, f, o, d, hits=_wrong(ref, i, face=-1, t=np.inf))
    # the right face at a wrong distance
    with pytest.raises(AssertionError, match="float64 says"):
        check_float64(v, f, o, d, hits=_wrong(ref, i, t=ref[0][i] * 1.5 + 1.0))
    # a hit outside the interval asked for
    with pytest.raises(AssertionError, match="outside"):
        check_float64(v, f, o, d, 0.0, float(ref[0][i]) * 0.5, hits=RefHits(*ref))
    # a farther face returned while a nearer one is clearly hit
    k = None
    for i2 in hit:
        r = float64_hits(tri64, o[i2], d[i2])
        behind = np.flatnonzero(r.clear_hit & (r.t > ref[0][i2] + 10 * r.t_tol) & (r.t > 0))
        if r.clear_hit[ref[1][i2]] and len(behind):
            k, i2 = int(behind[0]), int(i2)
            break
    assert k is not None, "no ray of the soup crosses two faces clearly"
    with pytest.raises(AssertionError, match="nearer than face"):
        check_float64(v, f, o, d, hits=_wrong(ref, i2, face=k, t=np.float32(r.t[k])))
    # any hit: False for a ray that clearly hits, True for one that clearly misses everything
    occ = ref[1] >= 0
    bad = occ.copy()
    bad[i] = False
    with pytest.raises(AssertionError, match="not occluded"):
        check_float64(v, f, o, d, occluded=bad)
    j = next(int(m) for m in miss if (lambda r: (r.clear_miss | (r.t + r.t_tol < 0)).all())(
        float64_hits(tri64, o[m], d[m])))
    bad = occ.copy()
    bad[j] = True
    with pytest.raises(AssertionError, match="every face is clearly missed"):
        check_float64(v, f, o, d, occluded=bad)
