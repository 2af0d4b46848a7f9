"""Evaluation of trained models: metrics, plots and the report.

May import: core, terrain, robots, sim, data, models, plan (it needs none today). Never train: train and
eval sit side by side at the top.
"""
