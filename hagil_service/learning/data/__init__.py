"""Landmark datasets in the `.npz` format of ../shared/datasets."""

from hagil_service.learning.data.dataset import LandmarkDataset, load_dataset

__all__ = ["LandmarkDataset", "load_dataset"]
