"""The paper's small-object detector: rendered dataset, training (Ultralytics, optional extra),
and the numpy + onnxruntime inference used at run time (:mod:`vgswarm.perception.detector`)."""
