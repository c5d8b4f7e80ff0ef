"""A tiny Game Boy ROM assembled here from opcodes (no third-party bytes), for the PyBoy wrapper tests.

Each frame (at the start of VBlank) it counts the frame in $C000-$C001, reads the joypad into
$C002 (high nibble Down/Up/Left/Right, low nibble Start/Select/B/A), and while a button is down
counts that frame in $C004, keeps the byte in $C003 and writes it to the background palette
BGP. Its VRAM is cleared, so the whole screen shows BGP's colour 0: white before any press,
light grey after A, dark grey after B.
"""

FRAMES, BUTTONS, LAST_PRESSED, PRESSED_FRAMES = 0xC000, 0xC002, 0xC003, 0xC004
#: $C003 after pressing each button.
BUTTON_BITS = {"a": 0x01, "b": 0x02, "right": 0x10, "left": 0x20, "up": 0x40, "down": 0x80}


def assemble(program):
    """``program``: list of bytes-likes, label strings ("name:") and ("jr", cond_opcode, "label")."""
    out, labels, fixups = bytearray(), {}, []
    for item in program:
        if isinstance(item, str):
            labels[item.rstrip(":")] = len(out)
        elif isinstance(item, tuple):
            _, opcode, label = item
            out += bytes([opcode, 0])
            fixups.append((len(out) - 1, label))
        else:
            out += bytes(item)
    for pos, label in fixups:
        offset = labels[label] - (pos + 1)
        assert -128 <= offset < 128
        out[pos] = offset & 0xFF
    return bytes(out)

JR, JR_NZ, JR_Z = 0x18, 0x20, 0x28
WAIT_VBLANK = [[0xF0, 0x44], [0xFE, 0x90]]  # ldh a,(LY); cp 144

PROGRAM = [
    [0xF3], [0x31, 0xFE, 0xDF],                       # di; ld sp,$DFFE
    [0xF0, 0x40], [0xE6, 0x80], ("jr", JR_Z, "lcd_off"),  # LCD already off? skip the wait
    "wait0:", *WAIT_VBLANK, ("jr", JR_NZ, "wait0"),
    [0xAF], [0xE0, 0x40],                             # xor a; ldh (LCDC),a: LCD off
    "lcd_off:",
    [0x21, 0x00, 0x80], [0x01, 0x00, 0x20],           # ld hl,$8000; ld bc,$2000
    "clear_vram:", [0xAF], [0x22], [0x0B], [0x78], [0xB1], ("jr", JR_NZ, "clear_vram"),
    [0x21, 0x00, 0xC0], [0x06, 0x05],                 # ld hl,$C000; ld b,5
    "clear_wram:", [0x22], [0x05], ("jr", JR_NZ, "clear_wram"),
    [0xE0, 0x47],                                     # ldh (BGP),a: all white
    [0x3E, 0x91], [0xE0, 0x40],                       # LCD on, BG on
    "main:", *WAIT_VBLANK, ("jr", JR_NZ, "main"),
    [0x21, 0x00, 0xC0], [0x34], ("jr", JR_NZ, "counted"), [0x23], [0x34],  # 16-bit frame counter
    "counted:",
    [0x3E, 0x20], [0xE0, 0x00], [0xF0, 0x00], [0xF0, 0x00],  # select the d-pad, read twice
    [0x2F], [0xE6, 0x0F], [0xCB, 0x37], [0x47],        # cpl; and $0F; swap a; ld b,a
    [0x3E, 0x10], [0xE0, 0x00], [0xF0, 0x00], [0xF0, 0x00],  # select the buttons
    [0x2F], [0xE6, 0x0F], [0xB0],                      # cpl; and $0F; or b
    [0xEA, 0x02, 0xC0], [0xA7], ("jr", JR_Z, "released"),   # ld ($C002),a; and a
    [0xEA, 0x03, 0xC0], [0xE0, 0x47],                  # last pressed; BGP = it
    [0x21, 0x04, 0xC0], [0x34],                        # frames with a button down
    "released:",
    [0x3E, 0x30], [0xE0, 0x00],
    "wait_end:", *WAIT_VBLANK, ("jr", JR_Z, "wait_end"),
    ("jr", JR, "main"),
]

def build_rom(title=b"SENSEITEST"):
    """The 32 KiB ROM-only cartridge with a valid header checksum."""
    rom = bytearray(0x8000)
    rom[0x100:0x104] = bytes([0x00, 0xC3, 0x50, 0x01])  # nop; jp $0150
    rom[0x134:0x134 + len(title)] = title
    code = assemble(PROGRAM)
    rom[0x150:0x150 + len(code)] = code
    check = 0
    for byte in rom[0x134:0x14D]:
        check = (check - byte - 1) & 0xFF
    rom[0x14D] = check
    total = sum(rom) - rom[0x14E] - rom[0x14F]
    rom[0x14E:0x150] = (total & 0xFFFF).to_bytes(2, "big")
    return bytes(rom)
