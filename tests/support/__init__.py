"""Test support shared by the whole suite: fixture plans and missions, GCS links to mock vehicles, tracking."""
