"""mapqual.formats: everything that touches bytes on disk — bags, clouds, meshes, OctoMap files, results.

It builds on `mapqual.core` and never imports the API or the CLI; `kinds` is the one table of
file kinds, the subpackages are files, recordings, sources, clouds, octomap and products.
"""
