"""Inputs: demonstration bundles (folders) and recordings (ROS bags, MCAP) converted into bundles."""

from studio.io.bundle import Bundle, BundleMeta, BundleWriter, open_bundle, parse_meta

__all__ = ["Bundle", "BundleMeta", "BundleWriter", "open_bundle", "parse_meta"]
