"""Images in: decoding under size limits in a bounded pool, the landmark backends models share, and
DetectHands."""
