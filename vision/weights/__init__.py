"""The shipped detector model folder (data only: ``model.yaml`` naming the stages detector, refiner and
corners as ``.onnx`` and ``.pt``, and ``MODEL_CARD.md``)."""
