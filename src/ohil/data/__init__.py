"""Demonstration data: the HDF5 store, generation, loaders and samplers."""
