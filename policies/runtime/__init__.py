"""Executing predicted action chunks at run time: temporal ensembling, observation histories
and latency-aware asynchronous execution, with their settings. Imports from ``policies.data``
only."""
