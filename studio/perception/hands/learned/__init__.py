"""The learned hand detector: MediaPipe Hands models (palm detection + 21 landmarks) with our own decoding."""
