"""The example's data: the batch format (`samples`), ETH/UCY, nuScenes through the devkit,
the generated traffic world and its nuScenes writer, and the sources' command-line options."""
