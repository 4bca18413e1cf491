"""Simulation: task suites on robosuite, scripted experts, log recording and rollout evaluation."""
