"""Runners: iterate a source of observations through the cycle, time it, write a results
folder (config, summary, products). The commands call one runner each."""
