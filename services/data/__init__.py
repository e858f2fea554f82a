"""Datasets of whole episodes: demonstration sets, LeRobot datasets in and out, and their export."""
