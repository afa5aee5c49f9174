"""Data: object models, BOP datasets (read and write), synthetic training data."""

from pymeshpose.data.bop import BopDataset, BopImage, BopInstance, BopWriter, load_bop_results, save_bop_results
from pymeshpose.data.objects import ObjectModel, compute_diameter, symmetry_transforms

__all__ = [
    "ObjectModel",
    "compute_diameter",
    "symmetry_transforms",
    "BopDataset",
    "BopImage",
    "BopInstance",
    "BopWriter",
    "load_bop_results",
    "save_bop_results",
]
