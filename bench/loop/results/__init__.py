"""The results: what a run concludes from its folder: the summary, the verdict and exit code,
the story of the run and its live narrator, the events no scenario planned."""
