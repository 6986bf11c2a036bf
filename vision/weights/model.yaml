kind: agilesight-detector
card: MODEL_CARD.md
stages:
  detector: {file: detector.onnx, checkpoint: detector.pt, input: [1, 256, 256]}
  refiner: {file: refiner.onnx, checkpoint: refiner.pt, input: [1, 64, 64]}
  corners: {file: corners.onnx, checkpoint: corners.pt, input: [1, 32, 32]}
