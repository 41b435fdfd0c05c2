"""The mutants: one deliberate bug each, as text replacements in a copy of the package.

Each mutant names the file (relative to ``src/bonsai_bvh``), the replacements (every ``old``
string must occur exactly once, so a mutant goes stale loudly when the code moves on), the tests
that should catch it, and why it is not equivalent. ``equivalent=True`` marks a mutant that cannot
change any result, tree or work count (kept to document the decision; not run).
"""

from __future__ import annotations

from dataclasses import dataclass, field

TRACE = ["tests/test_interval.py", "tests/test_builders.py", "tests/test_adversarial.py", "tests/test_quality_pins.py"]
SCALAR = ["tests/test_vector_tracer.py", "tests/test_builders.py", "tests/test_quality_pins.py"]
"""The scalar tracer (``traversal/wide.py``) is the reference the SIMD tracer is checked against, and
what width 2 traces."""
BUILD = ["tests/test_quality_pins.py", "tests/test_builders.py", "tests/test_adversarial.py"]
CHECK = ["tests/test_check.py", "tests/test_builders.py"]


@dataclass(frozen=True)
class Mutant:
    name: str
    file: str
    edits: tuple  # ((old, new), ...)
    tests: list = field(default_factory=lambda: list(TRACE))
    why: str = ""
    equivalent: bool = False


MUTANTS = [
    # ------------------------------------------------------------ traversal (the audit's survivors first)
    Mutant("intersect ignores t_max", "traversal/wide.py",
           (("    best_t = t_max\n    cull = widen(t_max, MARGIN)", "    best_t = np.float32(np.inf)\n    cull = np.float32(np.inf)"),
            ("hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)\n                if hit and t <= best_t:",
             "hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, np.float32(np.inf))\n"
             "                if hit and t <= best_t:")),
           tests=SCALAR + TRACE, why="t_max=0.5 returns a hit at t = 1"),
    Mutant("occluded ignores t_min", "traversal/wide.py",
           (("                hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, t_min, t_max)\n                if hit:\n",
             "                hit, t, u, v = watertight(tri, r, ox, oy, oz, kx, ky, kz, sx, sy, sz, np.float32(-np.inf), t_max)\n                if hit:\n"),),
           tests=SCALAR + TRACE, why="occluded on [2, 2.5] is True with hits only at 1 and 3"),
    Mutant("closest slab <= made <", "traversal/wide.py",
           (("            if t0 <= e1[c]:\n                # insertion", "            if t0 < e1[c]:\n                # insertion"),),
           tests=SCALAR + TRACE, why="boxes of zero length along the interval ([0, 0] from a surface) are skipped"),
    Mutant("any-hit slab <= made <", "traversal/wide.py",
           (("            if t0 <= e1[c]:\n                j = nh", "            if t0 < e1[c]:\n                j = nh"),),
           tests=SCALAR + TRACE, why="occluded on [0, 0] from a surface drops every hit"),
    Mutant("children visited far first", "traversal/wide.py",
           (("near first)\n                j = nh\n                while j > 0 and hit_d[j - 1] > t0:",
             "near first)\n                j = nh\n                while j > 0 and hit_d[j - 1] < t0:"),),
           tests=SCALAR + TRACE, why="node visits +36 %, triangle tests +28 %, hits equal (the pins)"),
    Mutant("no cull by the best hit", "traversal/wide.py",
           (("        if st_t[sp] > cull:\n            continue\n", ""),),
           tests=SCALAR + TRACE, why="more work per ray, hits equal (the pins)"),
    Mutant("no widening of the box exit", "traversal/wide.py", (("    t1 = widen(t1, ROBUST)\n", ""),),
           tests=SCALAR + TRACE, why="rays grazing a box face at its exit distance may lose the box"),
    Mutant("no cull margin", "traversal/wide.py",
           (("                        cull = widen(best_t, MARGIN)", "                        cull = best_t"),),
           tests=SCALAR + TRACE, why="a near-tie in a box entered just after the best hit is lost"),
    Mutant("any hit ignores its hits", "traversal/wide.py",
           (("                if hit:\n                    return True, visits, tests\n",
             "                if hit and t < t_min:\n                    return True, visits, tests\n"),),
           tests=SCALAR + TRACE, why="occluded answers False for every ray"),
    # ------------------------------------------------------------ the SIMD tracer
    Mutant("SIMD node test open at the exit", "traversal/vector.py",
           (("    t1 = vmin(t1, splat8f(t_hi))\n    store8f(dist, 0, t0)\n    return le_mask(t0, t1)",
             "    t1 = vmin(t1, splat8f(t_hi))\n    store8f(dist, 0, t0)\n    return lt_mask(t0, t1)"),),
           why="boxes of zero length along the interval are skipped at width 8"),
    Mutant("SIMD node test without exit widening", "traversal/vector.py",
           (("    t1 = vmax(vmul(t1, splat4f(UP)), vmul(t1, splat4f(DOWN)))  # widened: x UP above 0, x DOWN below\n", ""),),
           tests=["tests/test_vector_tracer.py", "tests/test_interval.py"], why="width 4 loses boxes grazed at their exit"),
    Mutant("SIMD node test exit narrowed", "traversal/vector.py",
           (("    t1 = vmax(vmul(t1, splat8f(UP)), vmul(t1, splat8f(DOWN)))", "    t1 = vmin(vmul(t1, splat8f(UP)), vmul(t1, splat8f(DOWN)))"),),
           tests=["tests/test_vector_tracer.py", "tests/test_interval.py"], why="width 8 loses boxes grazed at their exit"),
    Mutant("SIMD two children far first", "traversal/vector.py",
           (("                    if dist[k2] < dist[k]:\n                        k, k2 = k2, k\n                    st_node[sp] = ints[node, 6 * width + k2]",
             "                    if dist[k2] > dist[k]:\n                        k, k2 = k2, k\n                    st_node[sp] = ints[node, 6 * width + k2]"),),
           why="more work per ray, hits equal (the pins, the scalar comparison)"),
    Mutant("SIMD special lanes ignored", "traversal/vector.py",
           (("        while special != 0:\n            lane = ctz(special)\n            special &= special - 1\n            h, ts",
             "        while special < 0:\n            lane = ctz(special)\n            special &= special - 1\n            h, ts"),),
           why="rays through edges and vertices, and from surfaces, lose their hits"),
    Mutant("SIMD ties to the larger face", "traversal/vector.py",
           (("            if ts < best_t or best_f < 0 or (ts == best_t and f < best_f):\n                best_t, best_f, best_u, best_v = ts, f, vget",
             "            if ts < best_t or best_f < 0 or (ts == best_t and f > best_f):\n                best_t, best_f, best_u, best_v = ts, f, vget"),),
           why="stacked coplanar faces: another face than brute force's"),
    Mutant("SIMD early-out ignores edge lanes", "traversal/vector.py",
           (("        if (zero | inside) == 0:  # no lane within or on its edges: no hit",
             "        if inside == 0:  # no lane within or on its edges: no hit"),),
           why="a block whose only candidates have an edge function exactly 0 is skipped: rays through edges "
               "and vertices lose their hits"),
    Mutant("SIMD padding lanes tested", "traversal/vector.py",
           (("        valid = np.int64(15) if left >= 4 else (np.int64(1) << left) - 1\n        u, v, w, za, zb, zc, zero, inside = block_edges(blocks, blk * 40, rk, okx, oky, okz, sx, sy, sz, valid)\n        if (zero | inside) == 0:  # no lane within or on its edges: no hit",
             "        valid = np.int64(15)\n        u, v, w, za, zb, zc, zero, inside = block_edges(blocks, blk * 40, rk, okx, oky, okz, sx, sy, sz, valid)\n        if (zero | inside) == 0:  # no lane within or on its edges: no hit"),),
           why="equivalent (measured: survived 295 tests): a padding lane holds a point triangle at the origin, "
               "whose edge functions are exactly 0 for every ray, so it goes to the float64 test as a special lane "
               "and is rejected there (determinant 0); the mask only saves that detour, and the work counts "
               "count a block's real triangles",
           equivalent=True),
    Mutant("SIMD culls with the interval only", "traversal/vector.py",
           (("            if best_f >= 0:\n                cull = widen(best_t, MARGIN)\n", ""),),
           why="no cull by the best hit: more work per ray (the pins, the scalar comparison)"),
    Mutant("any hit near first", "traversal/wide.py",
           (("        for j in range(nh):\n            st_node[sp] = hit_c[j]", "        for j in range(nh - 1, -1, -1):\n            st_node[sp] = hit_c[j]"),),
           tests=SCALAR + TRACE, why="any-hit work +20-40 % on interiors (the pins)"),
    Mutant("SIMD any hit near first", "traversal/vector.py",
           (("                for j in range(nh - 1):  # near to far, the farthest visited next\n                    st_node[sp] = hc[j]\n"
             "                    st_cnt[sp] = hn[j]\n                    sp += 1\n                cur = hc[nh - 1]\n                cnt = hn[nh - 1]",
             "                for j in range(nh - 1, 0, -1):\n                    st_node[sp] = hc[j]\n"
             "                    st_cnt[sp] = hn[j]\n                    sp += 1\n                cur = hc[0]\n                cnt = hn[0]"),),
           why="any-hit work up at widths 4 and 8 (the pins, the scalar comparison)"),
    Mutant("packet bounds from one corner", "traversal/packet.py",
           (("    return vmin(vmin(vmul(x0, i0), vmul(x0, i1)), vmin(vmul(x1, i0), vmul(x1, i1)))",
             "    return vmul(x1, i1)"),),
           tests=["tests/test_vector_tracer.py"], why="the packet's entry is no longer a lower bound: missed hits"),
    Mutant("packet fallback skips a ray", "traversal/packet.py",
           (("            closest_rays(nodes, blocks, width, org, dirs, t_min, t_max, b, e, scratch,",
             "            closest_rays(nodes, blocks, width, org, dirs, t_min, t_max, b, e - 1, scratch,"),),
           tests=["tests/test_vector_tracer.py"], why="the last ray of every packet traced ray by ray keeps no hit"),
    Mutant("per-ray bounds sliced per chunk", "traversal/__init__.py",
           (("            args = (org[b:e], dirs[b:e], t_min[b:e], t_max[b:e], n_stack, BLOCK,\n                    out_t[b:e]",
             "            args = (org[b:e], dirs[b:e], t_min[b:e], t_max[:e - b], n_stack, BLOCK,\n                    out_t[b:e]"),),
           tests=["tests/test_interval.py"], why="every ray past the first chunk uses another ray's t_max"),
    # ------------------------------------------------------------ the triangle test
    Mutant("no sign-mix rejection", "traversal/triangle.py",
           (("        if (u < F0 or v < F0 or w < F0) and (u > F0 or v > F0 or w > F0):\n            return False, F0, F0, F0\n        # u, v, w",
             "        if u < F0 and v > F0 and w > F0 and u > F0:\n            return False, F0, F0, F0\n        # u, v, w"),),
           why="hits outside the triangle"),
    Mutant("closed interval made open at t_max", "traversal/triangle.py",
           (("    if not (abs(t) < F32_INF) or t < t_min or t > t_max:", "    if not (abs(t) < F32_INF) or t < t_min or t >= t_max:"),),
           why="asking again with t_max = hits.t loses the hit"),
    Mutant("no float64 path for zero edge functions", "traversal/triangle.py",
           (("    if u == F0 or v == F0 or w == F0:\n        hit, t, bu, bv, near = edges64",
             "    if False:\n        hit, t, bu, bv, near = edges64"),),
           why="tiny triangles (edge functions underflow float32) are missed"),
    Mutant("no near-zero recomputation", "traversal/triangle.py", (("    if near:\n        t = plane_t(", "    if False:\n        t = plane_t("),),
           why="a ray starting on a triangle hits it for one direction only"),
    Mutant("no snap to zero on the plane", "traversal/triangle.py",
           (("    if abs(num) <= bound:\n        return F0\n", ""),), why="t = 0 hits depend on the direction's sign"),
    Mutant("non-finite t accepted", "traversal/triangle.py",
           (("        if not (abs(t) < F32_INF):  # overflow", "        if False:  # overflow"),),
           why="hits with t = inf on tiny or huge triangles"),
    # ------------------------------------------------------------ layouts
    Mutant("collapse opens the smallest child", "layouts/wide.py", (("                        if a > best_a:", "                        if a < best_a or best < 0:"),),
           tests=["tests/test_quality_pins.py"], why="wide nodes of other children: more work per ray (the pins)"),
    # ------------------------------------------------------------ cost model and builders
    Mutant("leaf rule ignores the SAH", "kernels/sah.py",
           (("    return leaf_cost(n, ci) <= split_cost(sum_an, area, ct, ci)", "    return True"),), tests=BUILD,
           why="SAH +28-31 %, work per ray +70-87 % (the pins)"),
    Mutant("split cost without C_t", "kernels/sah.py", (("    return ct + ci * sum_an / area", "    return ci * sum_an / area"),),
           tests=BUILD, why="deeper trees (the pins)"),
    Mutant("bin index + 1", "kernels/bins.py", (("    x = (c - cmin) * scale\n    x = x if x > F0 else F0\n",
                                                  "    x = (c - cmin) * scale + np.float32(1)\n    x = x if x > F0 else F0\n"),),
           tests=["tests/test_bins.py", "tests/test_sbvh.py", "tests/test_quality_pins.py"],
           why="the scalar reference kernel (sbvh's object bins) bins off by one"),
    Mutant("binned sweep off by one bin", "builders/binned.py",
           (("            cost = half_area32(lx, ly, lz, ux, uy, uz) * np.float32(nl) + rarea[a, j + 1]",
             "            cost = half_area32(lx, ly, lz, ux, uy, uz) * np.float32(nl + 1) + rarea[a, j + 1]"),),
           tests=["tests/test_bins.py", "tests/test_quality_pins.py"], why="the scalar bin sweep miscounts"),
    Mutant("bin sweep ties to the first boundary", "builders/binned.py",
           (("                off = abs(2 * nl - n)\n                if cost < best or off < best_off:",
             "                off = abs(2 * nl - n)\n                if cost < best:"),),
           tests=["tests/test_fuzz_api.py"], why="a mesh of size 1e-30 builds chains (sbvh's object bins)"),
    Mutant("vector bin sweep ties to the first boundary", "kernels/bins.py",
           (("                off = abs(2 * nl - n)\n                if cost < best or off < best_off:",
             "                off = abs(2 * nl - n)\n                if cost < best:"),),
           tests=["tests/test_fuzz_api.py"], why="a mesh of size 1e-30 builds chains (binned, binned_pre)"),
    Mutant("bin scale may overflow", "builders/binned.py",
           (("        scales[a] = s if s < np.float32(np.inf) else np.float32(0)", "        scales[a] = s"),),
           tests=["tests/test_fuzz_api.py"], why="denormal coordinates build a chain"),
    Mutant("vector bin index + 1", "kernels/bins.py",
           (("    x = vmul(vsub(c, cmin4), scale4)\n", "    x = vadd(vmul(vsub(c, cmin4), scale4), splat4f(np.float32(1.0)))\n"),),
           tests=["tests/test_bins.py"] + BUILD, why="binned SAH +0.3 % (the pins), bins differ from the scalar ones"),
    Mutant("vector bin sweep off by one", "kernels/bins.py",
           (("            cost = row_half_area(acc) * np.float32(nl) + rarea[a, j + 1]",
             "            cost = row_half_area(acc) * np.float32(nl + 1) + rarea[a, j + 1]"),),
           tests=["tests/test_bins.py"] + BUILD, why="the SAH of the bins miscounted (the pins)"),
    Mutant("vector partition on the wrong side", "kernels/bins.py",
           (("        while i <= j and bin_index(rows[i, 4 + axis] - rows[i, axis], cmin, scale, nb) < split_bin:",
             "        while i <= j and bin_index(rows[i, 4 + axis] - rows[i, axis], cmin, scale, nb) <= split_bin:"),),
           tests=["tests/test_bins.py"] + BUILD, why="children hold the wrong references: wrong boxes (check) or SAH"),
    Mutant("sweep area from the wrong lanes", "kernels/simd.py",
           (("        dz = builder.fadd(lane[6], lane[2])", "        dz = builder.fadd(lane[6], lane[1])"),),
           tests=["tests/test_simd.py"] + BUILD, why="the sweep's areas are wrong (the pins)"),
    Mutant("sweep counts one reference too many", "builders/sweep.py",
           (("        cost = areas[k - 1] * np.float32(k - b) + ", "        cost = areas[k - 1] * np.float32(k - b + 1) + "),),
           tests=BUILD, why="SAH of the sweep's splits miscounted (the pins)"),
    Mutant("sweep ties to the first split", "builders/sweep.py",
           (("            if cost < best or off < best_off:", "            if cost < best:"),),
           tests=["tests/test_adversarial.py"], why="10^5 copies of a triangle build a chain"),
    Mutant("stable partition moves the wrong side", "builders/sweep.py",
           (("            left += f\n            right += 1 - f\n", "            left += 1 - f\n            right += f\n"),),
           tests=BUILD, why="the orders are scrambled: wrong boxes or wrong hits"),
    Mutant("pruning threshold halved", "builders/bonsai.py", (("    thr = threshold * mean\n", "    thr = threshold * mean * 0.5\n"),),
           tests=["tests/test_quality_pins.py", "tests/test_bonsai.py"], why="more mini-tree nodes opened (the pins)"),
    Mutant("unsplit straddler to the dearer side", "builders/sbvh.py",
           (("            d = WHOLE_LEFT if c_wl <= c_wr else WHOLE_RIGHT", "            d = WHOLE_LEFT if c_wl > c_wr else WHOLE_RIGHT"),),
           tests=["tests/test_quality_pins.py", "tests/test_sbvh.py"], why="sbvh SAH +1-2 % (the pins)"),
    Mutant("clip rounds inwards", "kernels/clip.py",
           (("    return f + (abs(f) * ROUND_REL + mag * ROUND_MAG + ROUND_ABS)", "    return f - (abs(f) * ROUND_REL + mag * ROUND_MAG + ROUND_ABS)"),),
           tests=["tests/test_sbvh.py", "tests/test_bonsais.py", "tests/test_presplit.py", "tests/test_builders.py"],
           why="split pieces no longer contain their part of the triangle"),
    Mutant("face boxes from two vertices", "kernels/aabb.py",
           (("            upper[i, k] = max(va, max(vb, vc))", "            upper[i, k] = max(va, vb)"),), tests=CHECK,
           why="boxes miss their triangle's third vertex: missed hits"),
    # ------------------------------------------------------------ the checker and the boundaries
    Mutant("check_bvh returns []", "metrics/check.py",
           (("    problems: list[str] = []\n", "    problems: list[str] = []\n    return problems\n"),), tests=CHECK,
           why="no problem is ever reported (all 353 tests passed)"),
    Mutant("check ignores child boxes", "metrics/check.py",
           (("        if not ok.all():\n            problems.append(f\"{int((~ok).sum())} child boxes", "        if False:\n            problems.append(f\"{int((~ok).sum())} child boxes"),),
           tests=CHECK, why="a child sticking out of its parent goes unreported"),
    Mutant("face index range off by one", "_validate.py", (("    if lo < 0 or hi >= n_vertices:", "    if lo < 0 or hi > n_vertices:"),),
           tests=["tests/test_api.py"], why="a face naming vertex V reaches a kernel"),
    Mutant("coordinate range unchecked", "_validate.py",
           (("        ok = bool(np.abs(out).max() <= MAX_COORDINATE)  # False for NaN too", "        ok = bool(np.isfinite(out).all())"),),
           tests=["tests/test_api.py"], why="coordinates beyond 1.8e18 reach the kernels"),
    Mutant("ray scan reads the first part only", "kernels/scan.py",
           (("    return bool(bad[:, 0].any()), bool(bad[:, 1].any())", "    return bool(bad[:1, 0].any()), bool(bad[:1, 1].any())"),),
           tests=["tests/test_api.py"], why="a bad ray past the first 16384 reaches the kernels"),
    Mutant("ray scan ignores the origin range", "kernels/scan.py",
           (("            ok_o &= (a0 <= lim) & (a1 <= lim) & (a2 <= lim)", "            ok_o &= (a0 == a0) & (a1 == a1) & (a2 == a2)"),),
           tests=["tests/test_api.py"], why="origins beyond 1.8e18 reach the kernels"),
    Mutant("parallel candidates without the spatial plane", "builders/split_partition.py",
           (("            if cand_axis[g, c] < 0 or trials[g, c, D_ACTION] == FINAL:",
             "            if cand_axis[g, c] < 0 or trials[g, c, D_ACTION] == FINAL or c == 2:"),),
           tests=["tests/test_bonsais.py", "tests/test_quality_pins.py"],
           why="bonsais' top levels never choose a spatial plane"),
    Mutant("parallel candidates all at the midpoint plane", "builders/split_partition.py",
           (("        evaluate_plane(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], cand_axis[g, c],\n"
             "                       cand_plane[g, c], ",
             "        evaluate_plane(lower, upper, face, vertices, faces, groups[g, 0], groups[g, 1], cand_axis[g, 0],\n"
             "                       cand_plane[g, 0], "),),
           tests=["tests/test_bonsais.py", "tests/test_quality_pins.py"], why="bonsais' top levels lose their candidate planes"),
    Mutant("leaf-range check off by one", "serialize.py",
           (("(fi + count.astype(np.int64) > r)", "(fi + count.astype(np.int64) > r + 1)"),),
           tests=["tests/test_serialize.py"], why="a file whose last leaf reads one reference past the end loads"),
]
