"""Plots (matplotlib, Agg backend) and tables; algorithms never plot."""
