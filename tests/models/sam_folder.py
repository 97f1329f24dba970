"""A tiny random transformers SamModel + SamProcessor folder, shared by the SAM tests."""

import torch


def tiny_sam_config():
    """8 x 8 patch grid: windows of 3 (padded to 9) with block 1 global; 32 x 32 low-res masks."""
    from transformers import SamConfig, SamMaskDecoderConfig, SamPromptEncoderConfig, SamVisionConfig

    vision = SamVisionConfig(hidden_size=32, output_channels=16, num_hidden_layers=3, num_attention_heads=2,
                             image_size=64, patch_size=8, window_size=3, global_attn_indexes=[1], num_pos_feats=8,
                             mlp_dim=48)
    prompt = SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=8, mask_input_channels=8)
    decoder = SamMaskDecoderConfig(hidden_size=16, mlp_dim=32, num_hidden_layers=2, num_attention_heads=2,
                                   iou_head_hidden_dim=16)
    return SamConfig(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)


def tiny_sam_folder(folder):
    """Write the tiny model (every parameter perturbed, so that the zero-initialised position
    tables matter) and its processor (longest edge 64) to ``folder`` -> (SamModel, SamProcessor)."""
    from transformers import SamImageProcessorPil, SamModel, SamProcessor

    torch.manual_seed(0)
    ref = SamModel(tiny_sam_config()).eval()
    with torch.no_grad():
        for p in ref.parameters():
            p.add_(torch.randn_like(p) * 0.2)
    ref.save_pretrained(folder)
    proc = SamProcessor(SamImageProcessorPil(size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
                                             mask_size={"longest_edge": 16}, mask_pad_size={"height": 16, "width": 16}))
    proc.save_pretrained(folder)
    return ref, proc
