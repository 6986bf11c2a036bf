"""The shipped keypoint detector (data only: ``detector.onnx``, ``detector.pt``, ``MODEL_CARD.md``)."""
