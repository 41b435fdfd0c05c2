"""Embree-style pre-splitting of triangles, then binned SAH: the paper's BinnedPre. (Being written.)"""
