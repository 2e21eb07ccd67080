"""A plugin whose import fails (a missing dependency)."""

raise ImportError("nn2mip_toy_broken needs the package 'frobnicate', which is not installed")
