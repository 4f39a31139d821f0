"""The application layer: what runs across studies (``reproduce``, ``export``), above them."""
