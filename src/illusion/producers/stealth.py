"""The honest (``none``) and ``stealth`` producers: filled in by the stealth work."""
