_target_: torch.optim.Adam
lr: 1.0e-3
weight_decay: 1.0e-4
fused: true             # one fused kernel per step (CPU and CUDA), same update as the default loop
