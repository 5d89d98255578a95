"""Biomechanical model of the casualty's arm (reaction forces, limits, collision), live safety monitor, MCAP recorder and bag analysis."""
