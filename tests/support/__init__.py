"""Helpers the tests share with the rig: parts that serve testing, not the product."""
