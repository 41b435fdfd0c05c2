"""BVH memory layouts: the binary layout every builder produces and the wide layouts for tracing."""
