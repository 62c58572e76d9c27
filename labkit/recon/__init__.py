"""Reconstruction of real RGB-D sequences, stage by stage.

- :mod:`labkit.recon.dense`: dense frame-to-model tracking against the TSDF raycast
  (KinectFusion-style; Open3D's tensor odometry on an image pyramid);
- :mod:`labkit.recon.loopcheck`: the check that a loop closure lowers the model's depth
  residual, or is undone;
- :mod:`labkit.recon.live`: the live view (a periodically rewritten PNG, or a widget in
  JupyterLab) fed while the sequence fuses.

The pipeline that chains them is :func:`labkit.reconstruction.reconstruct`.
"""
