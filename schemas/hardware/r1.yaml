# Huixi R1 edge SoC (SPEC section 7). Every number says where it comes from:
#   vendor      the vendor's / paper's published figure
#   assumption  ours. Those noted "calibrated" were fitted ONCE (python -m rhinovla_deploy.calibrate,
#               log least squares) to the paper's RhinoVLA-on-R1 numbers: the 4 stages with all
#               optimizations, the unoptimized 5.84 Hz and the 34.52 ms sequential 3-view encoding.
#               They are device-wide curves/overheads, identical for every model on R1; no stage has
#               its own factor.
name: r1
description: Huixi R1, 7 nm edge SoC, 8-core SIMT, software-managed on-chip scratchpad
int8_tops: {value: 500, source: vendor}
fp16_tflops: {value: 250, source: assumption, note: "INT8 rate / 2 (usual ratio); W8A16 GEMMs compute at the FP16 rate"}
cores: {value: 8, source: vendor}
dram_gbs: {value: 200, source: vendor, note: "about 200 GB/s DRAM"}
scratchpad_mib: {value: 16, source: assumption, note: "'large' in the paper; size not published"}
memory_efficiency: {value: 0.8, source: assumption, note: "fraction of DRAM bandwidth a streaming kernel reaches"}
gemm_efficiency_max: {value: 0.528, source: assumption, note: "calibrated; GEMM fraction of FP16 peak for large M and K*N"}
gemm_rows_half: {value: 312, source: assumption, note: "calibrated; GEMM rows (tokens) at which efficiency halves"}
gemm_weight_half: {value: 9240000, source: assumption, note: "calibrated; weight elements K*N at which efficiency halves (small GEMMs leave the 8 cores idle)"}
attention_efficiency: {value: 0.15, source: assumption, note: "NOT fitted (a free fit drives it to an implausible 0.04); fused attention at short sequences, x the same rows curve"}
launch_us: {value: 4.51, source: assumption, note: "calibrated; per kernel launch + scheduling (fusion cuts the kernel count)"}
host_ms: {value: 1.16, source: assumption, note: "calibrated; per control step: input upload, sync, result download"}
step_us: {value: 100, source: assumption, note: "per denoising step: host-side loop sync"}
