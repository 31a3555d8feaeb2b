"""Figures for reports and the CLI (matplotlib, written as PNG)."""
