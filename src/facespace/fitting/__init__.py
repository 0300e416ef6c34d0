"""Fitting: correspondences, energy terms, the optimiser wrapper and static model fits."""
