"""Subcommands of ``rotflow`` that live in their own modules; each exports ``command``."""
