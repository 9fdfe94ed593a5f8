"""Presentation: tables, figures and Rerun recordings of a study."""
