"""Schedulers for Problem 1: when each robot moves and waits, and which operator watches it."""
