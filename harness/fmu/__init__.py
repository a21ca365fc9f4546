"""Building the FMUs: pythonfmu packaging (:mod:`.build`), the native loader that lets C hosts
load them (:mod:`.native`) and the FMUs' documentation page (:mod:`.description`)."""
