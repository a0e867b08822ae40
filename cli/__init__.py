"""Command-line front ends (installed as ``fxh_cli``): argument parsing and printing only."""
