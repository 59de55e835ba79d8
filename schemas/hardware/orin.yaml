# NVIDIA Jetson AGX Orin (64 GB), the paper's reference platform (SPEC section 7). No number here is measured:
# we have no Orin. `spec` numbers are NVIDIA's; the stack numbers are `assumed` and every report lists them.
#   vendor  the paper's roofline: a flat 40% utilisation (17.2 of 43 TFLOPS), 5 us per kernel
#   eager   PyTorch eager on the Orin's Cortex-A78AE host: per-call dispatch about 2.5x a 2 GHz x86 core's
#           (the local profile measures ~13 us there), kernels queue behind the host (device: accelerator);
#           small-M GEMMs and attention on shape curves of an Ampere GPU (assumed, not fitted)
name: orin
description: NVIDIA Jetson AGX Orin 64 GB (Ampere GPU, 64 tensor cores, LPDDR5)
device: accelerator
dtype: bfloat16
default_stack: vendor
int8_tops: {value: 275, source: spec, note: "sparse INT8 TOPS, GPU + DLA"}
fp16_tflops: {value: 43, source: spec, note: "about 43 FP16 TFLOPS as quoted by the paper"}
cores: {value: 16, source: spec, note: "streaming multiprocessors"}
dram_gbs: {value: 203, source: spec, note: "about 203 GB/s LPDDR5"}
memory_efficiency: {value: 0.8, source: assumed, note: "fraction of DRAM bandwidth a streaming kernel reaches"}
cache_mib: {value: 4, source: spec, note: "GPU L2 cache (4 MB): the on-chip home of fused intermediates"}
cache_gbs: {value: 0, source: assumed, note: "0: no separate L2 rate"}
stacks:
  vendor:
    gemm_efficiency_max: {value: 0.4, source: assumed, note: "the paper's 40% utilisation (17.2 TFLOPS effective)"}
    gemm_rows_half: {value: 0, source: assumed, note: "flat efficiency, as the paper's roofline"}
    gemm_weight_half: {value: 0, source: assumed, note: "flat efficiency, as the paper's roofline"}
    gemm_overlap_loss: {value: 0.0, source: assumed, note: "max(compute, memory), as the paper's roofline"}
    attention_efficiency: {value: 0.4, source: assumed, note: "same 40% as GEMMs"}
    attention_rows_half: {value: 0, source: assumed, note: "flat"}
    attention_hd_half: {value: 0, source: assumed, note: "flat"}
    w8a16_efficiency_max: {value: 0.36, source: assumed, note: "0.9 x the GEMM rate: dequant in registers"}
    w8a16_rows_half: {value: 0, source: assumed, note: "flat"}
    w8a16_weight_half: {value: 0, source: assumed, note: "flat"}
    dequant_gelems: {value: 0, source: assumed, note: "0: inside the w8a16 rate"}
    dequant_rows: {value: 128, source: assumed, note: "unused while dequant_gelems is 0"}
    launch_us: {value: 5, source: assumed, note: "CUDA kernel launch"}
    host_ms: {value: 1.0, source: assumed, note: "per control step: camera upload, sync, result download"}
    step_us: {value: 50, source: assumed, note: "per denoising step: loop sync"}
  eager:
    gemm_efficiency_max: {value: 0.6, source: assumed, note: "cuBLAS bf16 at large sizes on Ampere"}
    gemm_rows_half: {value: 64, source: assumed, note: "small-M GEMMs (the expert's 51 rows) leave tensor cores idle"}
    gemm_weight_half: {value: 1000000, source: assumed, note: "small weights leave SMs idle"}
    gemm_overlap_loss: {value: 0.2, source: assumed, note: "imperfect overlap of weight streaming and MACs"}
    conv_efficiency: {value: 0.5, source: assumed, note: "cuDNN patch-embedding conv vs a GEMM"}
    attention_efficiency: {value: 0.3, source: assumed, note: "SDPA (flash / mem-efficient) in bf16"}
    attention_rows_half: {value: 64, source: assumed, note: "short query blocks"}
    attention_hd_half: {value: 32, source: assumed, note: "head dim 256 is beyond the flash kernels' sweet spot"}
    w8a16_efficiency_max: {value: 0.3, source: assumed, note: "weight-only int8 kernels (e.g. torchao) at half the bf16 rate"}
    w8a16_rows_half: {value: 64, source: assumed, note: "as the GEMM"}
    w8a16_weight_half: {value: 1000000, source: assumed, note: "as the GEMM"}
    dequant_gelems: {value: 0, source: assumed, note: "0: inside the w8a16 rate"}
    dequant_rows: {value: 128, source: assumed, note: "unused while dequant_gelems is 0"}
    simple_gelems: {value: 40, source: assumed, note: "bandwidth-bound: 203 GB/s x 0.8 / 4 bytes per element moved"}
    transcendental_gelems: {value: 30, source: assumed, note: "bandwidth-bound on a GPU"}
    copy_gelems: {value: 40, source: assumed, note: "bandwidth-bound"}
    norm_gelems: {value: 20, source: assumed, note: "two passes"}
    op_us: {value: 30, source: assumed, note: "eager dispatch per torch call on the A78AE host (~2.5x the local x86 core's measured ~13 us)"}
    queue_depth: {value: 1024, source: assumed, note: "CUDA's launch queue: about 1024 pending kernels before a launch blocks the host"}
    launch_us: {value: 5, source: assumed, note: "CUDA kernel launch"}
    host_ms: {value: 1.0, source: assumed, note: "camera upload, sync, result download"}
    step_us: {value: 50, source: assumed, note: "loop sync"}
