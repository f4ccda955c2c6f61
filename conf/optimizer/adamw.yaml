_target_: torch.optim.AdamW
lr: 1.0e-3
weight_decay: 1.0e-2
fused: true             # one fused kernel per step (CPU and CUDA), same update as the default loop
