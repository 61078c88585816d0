"""Policies for FMB: the scripted reference now; learned policies as they land."""
