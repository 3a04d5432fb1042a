# CSV files under the run directory (no service needed).
type: csv
