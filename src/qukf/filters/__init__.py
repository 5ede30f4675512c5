"""The filter core: generic over quaternion-block states, it knows nothing of any vehicle."""
