"""Thin CLIs, one per DVC stage: parse arguments, load config, call one package function."""
