"""The service's vehicles: the registry of links it may open, and each vehicle's live state from its own messages."""
