"""Global checkpoints and update files (formats with validation), aggregation and the task bank."""
