"""LIBERO suites through a worker process in their own venv (robosuite 1.4, which cannot share ours)."""
