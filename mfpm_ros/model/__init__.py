"""Body models: the shipped open model and SMPL-family files (``body_model``, loaded safely through
``safe_pickle``), SMPL's skeleton (``skeleton``), keypoint layouts and their maps onto a model
(``keypoints``), the fast keypoints-only forward (``forward``), and the open model's build from
Anny (``open_model_build``)."""
