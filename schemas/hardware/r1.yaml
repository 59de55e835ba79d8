# Huixi R1 edge SoC (SPEC section 7). Every number says where it comes from (rhinovla_deploy/hardware.py):
#   spec      the vendor's / paper's published figure
#   fitted    fitted by `python -m rhinovla_deploy.calibrate` to the paper's R1 stage table of RhinoVLA with all
#             optimizations (vision encoder, VLM backbone, action expert, others): the four figures named in
#             info.fitted_figures. The unoptimized 5.84 Hz and the 34.52 ms sequential encoding are NOT fitted:
#             they are predictions, reported beside their leave-one-out errors.
#   assumed   guesses; no R1 microbenchmark exists to measure them, and reports list them
name: r1
description: Huixi R1, 7 nm edge SoC, 8-core SIMT, software-managed on-chip scratchpad
device: accelerator
dtype: float16
default_stack: vendor
info:
  leave_one_out_ms: {vision_encoder: 20.71, vlm_backbone: 23.28, action_expert: 29.89, others: 2.48, baseline_ms: 184.31, sequential_vision_ms: 37.32}
  fitted_to_figures: &r1_table ["paper R1 RhinoVLA, all optimizations: vision_encoder 24.31 ms", "vlm_backbone 20.78 ms", "action_expert 36.71 ms", "others 3.74 ms"]
  fitted_figures:
    rhinovla/full/vendor/compile,w8a16,parallel_encoding/views=3/steps=5: [vision_encoder, vlm_backbone, action_expert, others]
int8_tops: {value: 500, source: spec}
fp16_tflops: {value: 250, source: assumed, note: "INT8 rate / 2 (the usual ratio); not published. Only peak x efficiency matters"}
cores: {value: 8, source: spec}
dram_gbs: {value: 200, source: spec, note: "about 200 GB/s DRAM"}
memory_efficiency: {value: 0.8, source: assumed, note: "fraction of DRAM bandwidth a streaming kernel reaches (typical LPDDR5 controllers)"}
cache_mib: {value: 16, source: assumed, note: "scratchpad 'large' in the paper; size not published"}
cache_gbs: {value: 0, source: assumed, note: "0: no separate on-chip rate (fused intermediates on chip cost nothing)"}
stacks:
  vendor:
    gemm_efficiency_max: {value: 0.6541, source: fitted, note: "GEMM fraction of FP16 peak for large M and K*N", fitted_to: *r1_table}
    gemm_rows_half: {value: 270.7, source: fitted, note: "GEMM rows (tokens) at which efficiency halves", fitted_to: *r1_table}
    gemm_weight_half: {value: 1.305e+07, source: fitted, note: "weight elements at which efficiency halves (small GEMMs leave the 8 cores idle)", fitted_to: *r1_table}
    gemm_overlap_loss: {value: 0.3, source: assumed, note: "a GEMM hides 70% of the shorter of MACs and weight streaming (the local CPU measures ~1.0 for cold weights; a fused NPU kernel double-buffers)"}
    attention_efficiency: {value: 0.15, source: assumed, note: "fused attention at short sequences (a free fit drives it to an implausible 0.04)"}
    attention_rows_half: {value: 270.7, source: fitted, note: "tied to gemm_rows_half (the same tiles)", fitted_to: *r1_table}
    attention_hd_half: {value: 0, source: assumed, note: "flat in head dim"}
    w8a16_efficiency_max: {value: 0.6541, source: fitted, note: "tied to gemm_efficiency_max: the MACs run at the FP16 rate after the dequant", fitted_to: *r1_table}
    w8a16_rows_half: {value: 270.7, source: fitted, note: "tied to gemm_rows_half", fitted_to: *r1_table}
    w8a16_weight_half: {value: 1.305e+07, source: fitted, note: "tied to gemm_weight_half", fitted_to: *r1_table}
    dequant_gelems: {value: 1000, source: assumed, note: "int8 -> FP16 + scale in the vector units: 8 cores x 128 lanes x ~1 GHz"}
    dequant_rows: {value: 128, source: assumed, note: "rows per tile: each weight tile is dequantized once per 128 rows"}
    launch_us: {value: 5.0, source: assumed, note: "per kernel launch + scheduling, as a CUDA-class launch"}
    host_ms: {value: 1.137, source: fitted, note: "per control step: input upload, sync, result download", fitted_to: *r1_table}
    step_us: {value: 100, source: assumed, note: "per denoising step: host-side loop sync"}
