"""Acoustic terrain classifiers (DCNN-ST of Valada and Burgard 2017, and baselines).

Implements the belief-source interface that :mod:`terrain_gym` environments consume.
"""
