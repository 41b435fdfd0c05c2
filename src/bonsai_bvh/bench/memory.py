"""Peak memory of one build, measured in a child process (``python -m bonsai_bvh.bench.memory``).

The child loads the scene, compiles (or loads) the kernels with a build of 20,000 generated
triangles (every code path of the builders) and a one-triangle build, resets the
kernel's peak-RSS counter (``/proc/self/clear_refs``, value 5, Linux), runs the build once under
``tracemalloc``, and prints one JSON line:

* ``peak_rss_bytes``: the build's peak resident set above the resident set just before it
  (VmHWM after - VmRSS before), which counts everything: numpy arrays, arrays allocated inside
  Numba kernels, allocator slack;
* ``traced_peak_bytes``: the peak of what Python's allocators saw during the build (numpy arrays
  created in the Python drivers; not those allocated inside kernels);
* ``structure_bytes``: the finished tree (``BVH.nbytes``), and the builder's own report.

The same is available for a peer (``--peer embree``): its build inside the child.

``--count-allocations`` (Linux, needs a C compiler) measures every builder and peer one way: the
child runs with a small allocation counter preloaded (``LD_PRELOAD``; the C source is
``COUNTER_SOURCE`` below, compiled once into the temp folder). It wraps ``malloc``, ``calloc``,
``realloc``, ``free``, the aligned allocators and the anonymous ``mmap``/``munmap`` calls made
outside the C allocator (Embree's and LLVM's own pools, Python's arenas), and adds:

* ``heap_allocated_bytes``: every byte requested during the build, added up (what Valgrind's
  "total heap usage ... bytes allocated" counts, the paper's measure, plus those mappings);
* ``heap_peak_bytes``: the most bytes held at once during the build, above what was held before
  it (usable sizes of live blocks plus live mappings);
* ``heap_calls``: the number of allocations.

Unlike the resident set, these count memory that was allocated but never touched.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tracemalloc
from pathlib import Path


COUNTER_SOURCE = r"""#define _GNU_SOURCE
#include <stddef.h>
#include <stdint.h>
#include <malloc.h>
#include <sys/mman.h>
#include <sys/syscall.h>
#include <unistd.h>
#include <errno.h>
#include <string.h>

extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void __libc_free(void *);
extern void *__libc_memalign(size_t, size_t);

static long long live, peak, allocated, calls;
static int lock;
#define TABLE 65536
static uintptr_t maps_addr[TABLE];
static size_t maps_len[TABLE];

static void add(long long usable, size_t requested) {
    long long now = __atomic_add_fetch(&live, usable, __ATOMIC_RELAXED);
    __atomic_add_fetch(&allocated, (long long)requested, __ATOMIC_RELAXED);
    __atomic_add_fetch(&calls, 1, __ATOMIC_RELAXED);
    long long p = __atomic_load_n(&peak, __ATOMIC_RELAXED);
    while (now > p && !__atomic_compare_exchange_n(&peak, &p, now, 1, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {}
}
static void sub(long long usable) { __atomic_sub_fetch(&live, usable, __ATOMIC_RELAXED); }

void *malloc(size_t n) { void *p = __libc_malloc(n); if (p) add(malloc_usable_size(p), n); return p; }
void *calloc(size_t a, size_t b) { void *p = __libc_calloc(a, b); if (p) add(malloc_usable_size(p), a * b); return p; }
void free(void *p) { if (p) { sub(malloc_usable_size(p)); __libc_free(p); } }
void *realloc(void *p, size_t n) {
    long long old = p ? (long long)malloc_usable_size(p) : 0;
    void *q = __libc_realloc(p, n);
    if (q || n == 0) { sub(old); if (q) add(malloc_usable_size(q), n); }
    return q;
}
void *memalign(size_t a, size_t n) { void *p = __libc_memalign(a, n); if (p) add(malloc_usable_size(p), n); return p; }
void *aligned_alloc(size_t a, size_t n) { return memalign(a, n); }
int posix_memalign(void **out, size_t a, size_t n) {
    void *p = __libc_memalign(a, n); if (!p) return ENOMEM; add(malloc_usable_size(p), n); *out = p; return 0;
}
void *valloc(size_t n) { return memalign(4096, n); }
void *pvalloc(size_t n) { return memalign(4096, (n + 4095) & ~(size_t)4095); }

/* anonymous mappings made outside the C allocator (Embree's and LLVM's own pools, Python arenas) */
static void map_add(void *p, size_t n) {
    while (__atomic_exchange_n(&lock, 1, __ATOMIC_ACQUIRE)) {}
    size_t h = ((uintptr_t)p >> 12) % TABLE;
    for (size_t k = 0; k < TABLE; k++, h = (h + 1) % TABLE)
        if (maps_addr[h] == 0 || maps_addr[h] == (uintptr_t)-1) { maps_addr[h] = (uintptr_t)p; maps_len[h] = n; break; }
    __atomic_store_n(&lock, 0, __ATOMIC_RELEASE);
    add(n, n);
}
static size_t map_remove(void *p) {
    size_t n = 0;
    while (__atomic_exchange_n(&lock, 1, __ATOMIC_ACQUIRE)) {}
    size_t h = ((uintptr_t)p >> 12) % TABLE;
    for (size_t k = 0; k < TABLE && maps_addr[h] != 0; k++, h = (h + 1) % TABLE)
        if (maps_addr[h] == (uintptr_t)p) { n = maps_len[h]; maps_addr[h] = (uintptr_t)-1; break; }
    __atomic_store_n(&lock, 0, __ATOMIC_RELEASE);
    return n;
}
void *mmap(void *a, size_t n, int prot, int flags, int fd, off_t off) {
    long r = syscall(SYS_mmap, a, n, prot, flags, fd, off);
    if (r < 0 && r > -4096) { errno = (int)-r; return MAP_FAILED; }
    if (r == -1) return MAP_FAILED;
    if ((flags & MAP_ANONYMOUS) && !(flags & MAP_FIXED)) map_add((void *)r, n);
    return (void *)r;
}
void *mmap64(void *a, size_t n, int prot, int flags, int fd, off_t off) { return mmap(a, n, prot, flags, fd, off); }
int munmap(void *a, size_t n) {
    size_t m = map_remove(a);
    if (m) sub(m);
    return (int)syscall(SYS_munmap, a, n);
}

/* read: live, peak, allocated, calls; reset: peak = live, allocated = calls = 0 */
void bonsai_counter_read(long long *out) { out[0] = live; out[1] = peak; out[2] = allocated; out[3] = calls; }
void bonsai_counter_reset(void) { peak = live; allocated = 0; calls = 0; }
"""


def counter_library() -> str | None:
    """Path of the compiled allocation counter (built on first use), or None without a compiler."""
    import hashlib
    import shutil
    import subprocess
    import tempfile

    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None or not sys.platform.startswith("linux"):
        return None
    tag = hashlib.sha256(COUNTER_SOURCE.encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / "bonsai-bvh-alloc-counter"
    lib = folder / f"counter-{tag}.so"
    if not lib.exists():
        folder.mkdir(parents=True, exist_ok=True)
        src = folder / f"counter-{tag}.c"
        src.write_text(COUNTER_SOURCE)
        tmp = folder / f"counter-{tag}.{os.getpid()}.so"
        r = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(tmp), str(src)], capture_output=True, text=True)
        if r.returncode != 0:
            return None
        os.replace(tmp, lib)
    return str(lib)


def _counter():
    """The preloaded counter's read / reset functions, or None when it is not preloaded."""
    import ctypes

    pre = os.environ.get("LD_PRELOAD", "")
    path = next((x for x in pre.split(":") if "bonsai-bvh-alloc-counter" in x), None)
    if not path:
        return None
    lib = ctypes.CDLL(path)
    buf = (ctypes.c_longlong * 4)()

    def read():
        lib.bonsai_counter_read(buf)
        return list(buf)

    return read, lib.bonsai_counter_reset


def _status(key: str) -> int:
    """A ``/proc/self/status`` field in bytes (0 where there is no procfs)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def measure(scene: str, method: str | None, threads: int, peer: str | None = None, options: dict | None = None) -> dict:
    import numpy as np

    import bonsai_bvh

    mesh = bonsai_bvh.load_mesh(scene) if scene != "demo" else bonsai_bvh.scenes.demo()
    tiny_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    tiny_f = np.array([[0, 1, 2]], np.int32)
    if peer is None:
        # warm up on a mesh that takes every code path (splits, growth, groups, top-tree treelets):
        # a kernel compiled during the measured build would count LLVM's allocations (measured:
        # 8.8 million calls and 1.3 GB more on the composite scene)
        rng = np.random.default_rng(0)
        c = rng.random((20000, 3)) * 40
        small = (c[:, None, :] + rng.standard_normal((20000, 3, 3)) * 0.3).reshape(-1, 3)
        big = rng.random((60, 3)) * 40
        warm_v = np.concatenate([small, big]).astype(np.float32)
        warm_f = np.arange(len(warm_v), dtype=np.int32).reshape(-1, 3)
        bonsai_bvh.build(warm_v, warm_f, method=method, n_threads=threads, **(options or {}))
        bonsai_bvh.build(tiny_v, tiny_f, method=method, n_threads=threads, **(options or {}))
    else:
        from .peers import PEERS

        p = PEERS[peer]()
        p.build(tiny_v, tiny_f)
    counter = _counter()
    reset = _reset_peak()
    before = _status("VmRSS")
    if counter is not None:
        live0 = counter[0]()[0]
        counter[1]()
    tracemalloc.start()
    if peer is None:
        bvh = bonsai_bvh.build(mesh, method=method, n_threads=threads, **(options or {}))
    else:
        p = PEERS[peer]()
        p.build(mesh.vertices, mesh.faces)
        bvh = None
    counted = counter[0]() if counter is not None else None
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    peak = _status("VmHWM")
    out = {"scene": Path(scene).name, "method": method, "peer": peer, "threads": threads,
           "peak_rss_bytes": max(0, peak - before) if reset else None, "traced_peak_bytes": int(traced),
           "rss_before_bytes": before}
    if counted is not None:
        out.update(heap_peak_bytes=int(counted[1] - live0), heap_allocated_bytes=int(counted[2]),
                   heap_calls=int(counted[3]))
    if bvh is not None:
        out["structure_bytes"] = bvh.nbytes
        out["builder"] = {k: v for k, v in bvh.build_stats.items() if "bytes" in k or k == "reference_capacity"}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--method")
    ap.add_argument("--peer")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--options", default="{}", help="builder options as JSON")
    ap.add_argument("--count-allocations", action="store_true",
                    help="run under the preloaded allocation counter (heap_* fields)")
    a = ap.parse_args(argv)
    if a.count_allocations and _counter() is None:
        lib = counter_library()
        if lib is None:
            print("no C compiler for the allocation counter", file=sys.stderr)
            return 2
        env = dict(os.environ, LD_PRELOAD=":".join(x for x in (lib, os.environ.get("LD_PRELOAD")) if x))
        args = [sys.executable, "-m", "bonsai_bvh.bench.memory"] + list(sys.argv[1:] if argv is None else argv)
        os.execve(sys.executable, args, env)
    print(json.dumps(measure(a.scene, a.method, a.threads, a.peer, json.loads(a.options))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
