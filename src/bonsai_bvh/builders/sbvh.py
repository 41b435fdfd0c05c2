"""SBVH: spatial splits in a binned SAH builder (Stich, Friedrich, Dietrich, "Spatial Splits in
Bounding Volume Hierarchies", HPG 2009); the paper's BinnedS. (Being written.)"""
