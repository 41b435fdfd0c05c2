"""Seeded fuzzers of bonsai-bvh's entry points.

Each fuzzer module exposes ``NAME``, ``make_case(seed, index) -> Case`` (deterministic: the same
seed and index give the same files and arguments) and ``run_case(case, folder) -> Outcome``
(writes the case's files under ``folder`` and classifies what the library did). ``harness.run``
drives one in-process (the short run of the test suite) or in a worker process with a memory
cap, a per-case timeout and a peak-memory measure (the long run).

Fuzzers here:

``mesh`` (``files.py``)
    Mutated mesh files in every format ``load_mesh`` reads (OBJ, PLY ASCII and binary of both
    byte orders, STL ASCII and binary, OFF, glTF with external and data-URI buffers, GLB,
    instance JSON, each optionally gzipped), path attacks on the files a glTF or an instance
    file refers to (``..``, absolute paths, ``%2e%2e``, schemes, symbolic links; a secret file
    lies outside each case's folder), and expansion bombs (gzip, glTF node graphs, instance
    chains, huge declared counts).
``npz`` (``npz.py``)
    Saved trees of several builders, damaged at the zip, ``.npy`` header, array and metadata
    levels, with and without a recomputed digest; a tree that loads must trace the hits of
    testing every triangle.

``api`` (``api.py``)
    Hostile arrays, options and rays through ``build``, the queries and both tracers: odd dtypes,
    shapes, layouts and values (NaN, inf, out of range, denormal, duplicates, degenerate
    triangles), misspelled and out-of-range options; a result that is returned must be right (a
    sound tree, the hits of testing every triangle).

Run ``python -m tests.fuzz --help`` from the repository root.
"""

from . import api, files, npz  # noqa: E402

#: name -> fuzzer module; add new fuzzers here.
FUZZERS = {files.NAME: files, npz.NAME: npz, api.NAME: api}
