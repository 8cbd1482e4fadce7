"""Results and benchmark loading, statistics and plots. Reads files; imports nothing of ours."""
