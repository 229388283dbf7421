"""Rendering from the tables: HDR images of the sky and the planet (image, image_kernels), the
tables as EXR textures (table_export) and the realtime pyrender preview (preview). Camera models
and image files live below, in atmos_warp (cameras, image_io), shared with the fit."""
