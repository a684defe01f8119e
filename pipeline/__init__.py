"""Offline stages of fibercal: capture, extract, align, train, evaluate, export."""
