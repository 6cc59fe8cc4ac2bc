# Parameter scan of the main model: over = {model key: [values]} (several keys: every
# combination), e.g. 'scan.over={stiffness:[15000,20000,25000]}' or, for a vector's
# component, 'scan.over={stiffness.0:[6000,8000]}'; every point is an ordinary run with its
# own cached stores; one table, one figure (fig_scan.png) and report.json's `scan`, the API's
# Results.scan an xarray Dataset with the keys as dimensions. Defaults:
# pipeline/config/schema.py (ScanConfig)
defaults:
  - scan_schema
  - _self_
