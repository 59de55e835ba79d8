# NVIDIA Jetson AGX Orin (64 GB), the paper's reference platform (SPEC section 7). The paper's
# roofline assumes a flat 40% utilisation (17.2 of 43 TFLOPS); we keep that: no size curves
# (rows_half = weight_half = 0). Nothing here is fitted to any measurement.
name: orin
description: NVIDIA Jetson AGX Orin 64 GB (Ampere GPU, 64 tensor cores, LPDDR5)
int8_tops: {value: 275, source: vendor, note: "sparse INT8 TOPS, GPU + DLA"}
fp16_tflops: {value: 43, source: vendor, note: "about 43 FP16 TFLOPS as quoted by the paper"}
cores: {value: 16, source: vendor, note: "streaming multiprocessors"}
dram_gbs: {value: 203, source: vendor, note: "about 203 GB/s LPDDR5"}
scratchpad_mib: {value: 4, source: assumption, note: "L2 cache (4 MB) as the on-chip home of fused intermediates"}
memory_efficiency: {value: 0.8, source: assumption, note: "fraction of DRAM bandwidth a streaming kernel reaches"}
gemm_efficiency_max: {value: 0.4, source: assumption, note: "the paper's 40% utilisation (17.2 TFLOPS effective)"}
gemm_rows_half: {value: 0, source: assumption, note: "flat efficiency, as the paper's roofline"}
gemm_weight_half: {value: 0, source: assumption, note: "flat efficiency, as the paper's roofline"}
attention_efficiency: {value: 0.4, source: assumption, note: "same 40% as GEMMs"}
launch_us: {value: 5, source: assumption, note: "CUDA kernel launch, eager"}
host_ms: {value: 1.0, source: assumption, note: "per control step: camera upload, sync, result download"}
step_us: {value: 50, source: assumption, note: "per denoising step: loop sync"}
