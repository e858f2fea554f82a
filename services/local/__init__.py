"""Local launch: replay, learner and one actor in one process (`vtt local`), its run folder and report."""
