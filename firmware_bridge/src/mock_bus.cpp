#include "ngpmpc/bus/mock_bus.h"
#include "ngpmpc/common/clock.h"

#include <fcntl.h>
#include <linux/can/error.h>
#include <linux/futex.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <ctime>
#include <stdexcept>
#include <thread>

namespace ngpmpc::bus {
namespace {

constexpr uint64_t kMagic = 0x4e47504d4255534bull;  // "NGPMBUSK"
constexpr uint32_t kVersion = 1;
constexpr uint32_t kSlots = 4096;
constexpr int64_t kHoleTimeoutNs = 5'000'000;     // a claimed slot unpublished this long: skip it
constexpr int64_t kHoleGiveUpNs = 2'000'000'000;  // ... and never published: lost

struct Slot {
  std::atomic<uint64_t> seq;  // index + 1 once published; 0 while being written
  uint32_t sender;
  uint32_t reserved;
  int64_t timestamp_ns;
  can_frame frame;
};

struct Header {
  std::atomic<uint64_t> magic;
  uint32_t version, slots;
  std::atomic<uint64_t> write_seq;
  std::atomic<uint32_t> futex;  // bumped on every publish and every fault change
  std::atomic<uint32_t> next_endpoint;
  std::atomic<uint32_t> drop_ppm, corrupt_ppm, duplicate_ppm, delay_us;
  std::atomic<int64_t> bus_off_until_ns, partition_until_ns;
  std::atomic<uint64_t> published, dropped, corrupted, duplicated, partitioned, refused_bus_off;
};

struct Ring {
  Header header;
  Slot slots[kSlots];
};

std::string shmPath(const std::string& name) { return "/dev/shm/ngpmpc-mockbus-" + name; }

long futexCall(std::atomic<uint32_t>* addr, int op, uint32_t val, const timespec* timeout) {
  return syscall(SYS_futex, reinterpret_cast<uint32_t*>(addr), op, val, timeout, nullptr, 0);
}

void wakeAll(Header& h) {
  h.futex.fetch_add(1, std::memory_order_release);
  futexCall(&h.futex, FUTEX_WAKE, INT32_MAX, nullptr);
}

// Maps the ring of bus `name`, creating and initialising it if it does not exist yet.
Ring* mapRing(const std::string& name) {
  validateMockBusName(name);
  const std::string path = shmPath(name);
  bool creator = false;
  int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_EXCL | O_CLOEXEC, 0660);
  if (fd >= 0) {
    creator = true;
    if (::ftruncate(fd, sizeof(Ring)) != 0) {
      const int e = errno;
      ::close(fd);
      ::unlink(path.c_str());
      throw std::runtime_error("mock bus " + name + ": cannot size " + path + ": " + strerror(e));
    }
  } else if (errno == EEXIST) {
    fd = ::open(path.c_str(), O_RDWR | O_CLOEXEC);
  }
  if (fd < 0)
    throw std::runtime_error("mock bus " + name + ": cannot open " + path + ": " + strerror(errno));
  // A joiner may arrive while the creator is still sizing the file: wait for it briefly.
  struct stat st {};
  for (int i = 0; i < 1000 && ::fstat(fd, &st) == 0 && size_t(st.st_size) < sizeof(Ring); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  if (size_t(st.st_size) < sizeof(Ring)) {
    ::close(fd);
    throw std::runtime_error("mock bus " + name + ": " + path + " has " +
                             std::to_string(st.st_size) + " bytes, expected " +
                             std::to_string(sizeof(Ring)));
  }
  void* p = ::mmap(nullptr, sizeof(Ring), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
  ::close(fd);
  if (p == MAP_FAILED)
    throw std::runtime_error("mock bus " + name + ": mmap failed: " + strerror(errno));
  Ring* ring = static_cast<Ring*>(p);
  Header& h = ring->header;
  if (creator) {  // the file is zero-filled: set the constants, then the magic last
    h.version = kVersion;
    h.slots = kSlots;
    h.magic.store(kMagic, std::memory_order_release);
  } else {
    for (int i = 0; i < 1000 && h.magic.load(std::memory_order_acquire) != kMagic; ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    if (h.magic.load(std::memory_order_acquire) != kMagic || h.version != kVersion ||
        h.slots != kSlots) {
      ::munmap(p, sizeof(Ring));
      throw std::runtime_error("mock bus " + name + ": " + path +
                               " is not a mock bus of this version (remove it)");
    }
  }
  return ring;
}

uint32_t ppm(double rate) { return uint32_t(std::lround(rate * 1e6)); }

class MockBusEndpoint final : public CanTransport {
 public:
  MockBusEndpoint(const std::string& name, Ring* ring)
      : name_("mock:" + name), ring_(ring), h_(ring->header) {
    id_ = h_.next_endpoint.fetch_add(1) + 1;
    cursor_ = h_.write_seq.load(std::memory_order_acquire);
    rng_ = 0x9E3779B97F4A7C15ull ^ (uint64_t(::getpid()) << 32) ^ id_;
    if (rng_ == 0) rng_ = 1;
  }
  ~MockBusEndpoint() override { ::munmap(ring_, sizeof(Ring)); }

  bool send(const can_frame& frame) override {
    const int64_t now = monotonicNs();
    if (now < h_.bus_off_until_ns.load(std::memory_order_relaxed)) {
      h_.refused_bus_off.fetch_add(1, std::memory_order_relaxed);
      ++counters_.send_failed;
      return false;
    }
    ++counters_.sent;
    if (now < h_.partition_until_ns.load(std::memory_order_relaxed)) {
      h_.partitioned.fetch_add(1, std::memory_order_relaxed);
      return true;  // on the wire, heard by nobody
    }
    if (chance(h_.drop_ppm.load(std::memory_order_relaxed))) {
      h_.dropped.fetch_add(1, std::memory_order_relaxed);
      return true;
    }
    can_frame f = frame;
    if (f.len > 0 && chance(h_.corrupt_ppm.load(std::memory_order_relaxed))) {
      const uint64_t bit = next() % (uint64_t(f.len) * 8);
      f.data[bit / 8] ^= uint8_t(1u << (bit % 8));
      h_.corrupted.fetch_add(1, std::memory_order_relaxed);
    }
    publish(f, now);
    if (chance(h_.duplicate_ppm.load(std::memory_order_relaxed))) {
      h_.duplicated.fetch_add(1, std::memory_order_relaxed);
      publish(f, now);
    }
    wakeAll(h_);
    return true;
  }

  ReceiveStatus receive(ReceivedFrame* out, int64_t deadline_ns) override {
    // The hole timer lives across calls (a reader with short deadlines must still skip it).
    int64_t& hole_since = hole_since_;
    if (hole_cursor_ != cursor_) {
      hole_cursor_ = cursor_;
      hole_since = 0;
    }
    for (;;) {
      const int64_t now = monotonicNs();
      if (const ReceiveStatus s = busOffTransition(out, now); s == ReceiveStatus::kErrorFrame)
        return s;
      const uint32_t futex_value = h_.futex.load(std::memory_order_acquire);
      if (const ReceiveStatus s = lateFrame(out, now); s == ReceiveStatus::kFrame) return s;
      Slot& slot = ring_->slots[cursor_ % kSlots];
      const uint64_t seq = slot.seq.load(std::memory_order_acquire);
      if (seq == cursor_ + 1) {
        ReceivedFrame copy;
        copy.frame = slot.frame;
        copy.timestamp_ns = slot.timestamp_ns;
        const uint32_t sender = slot.sender;
        std::atomic_thread_fence(std::memory_order_acquire);
        if (slot.seq.load(std::memory_order_relaxed) != seq) {
          overrun();
          continue;
        }
        const int64_t due = copy.timestamp_ns + int64_t(h_.delay_us.load()) * 1000;
        if (due > now) {  // delayed delivery: wait for it, in order
          if (due > deadline_ns) {
            sleepUntil(deadline_ns);
            return ReceiveStatus::kTimeout;
          }
          sleepUntil(due);
        }
        ++cursor_;
        hole_since = 0;
        if (sender == id_) continue;  // vcan: a sender does not hear itself
        *out = copy;
        ++counters_.received;
        return ReceiveStatus::kFrame;
      }
      if (seq > cursor_ + 1) {  // overwritten before we read it
        overrun();
        continue;
      }
      // Not published yet. A claimed slot whose sender died stays a hole: skip it after a while.
      if (h_.write_seq.load(std::memory_order_acquire) > cursor_) {
        if (hole_since == 0 || hole_cursor_ != cursor_) {
          hole_since = now;
          hole_cursor_ = cursor_;
        }
        if (now - hole_since > kHoleTimeoutNs) {
          // Go on past it, but keep watching: a sender that was only held up (descheduled
          // between claiming and publishing) publishes it later, and it is delivered then.
          if (holes_used_ < holes_.size())
            holes_[holes_used_++] = {cursor_, now};
          else
            ++counters_.overruns;
          ++cursor_;
          hole_since = 0;
          continue;
        }
      }
      if (now >= deadline_ns) return ReceiveStatus::kTimeout;
      int64_t wait_until = deadline_ns;
      if (hole_since) wait_until = std::min(wait_until, now + 1'000'000);
      const int64_t off = h_.bus_off_until_ns.load(std::memory_order_relaxed);
      if (off > now) wait_until = std::min(wait_until, off);
      const int64_t dt = std::max<int64_t>(wait_until - now, 1000);
      timespec ts{time_t(dt / 1'000'000'000), long(dt % 1'000'000'000)};
      futexCall(&h_.futex, FUTEX_WAIT, futex_value, &ts);
    }
  }

  BusState state() const override {
    return monotonicNs() < h_.bus_off_until_ns.load(std::memory_order_relaxed)
               ? BusState::kBusOff
               : BusState::kErrorActive;
  }
  TransportCounters counters() const override { return counters_; }
  const std::string& name() const override { return name_; }

 private:
  void publish(const can_frame& f, int64_t now) {
    const uint64_t seq = h_.write_seq.fetch_add(1, std::memory_order_acq_rel);
    Slot& slot = ring_->slots[seq % kSlots];
    slot.seq.store(0, std::memory_order_relaxed);
    std::atomic_thread_fence(std::memory_order_release);
    slot.sender = id_;
    slot.timestamp_ns = now;
    slot.frame = f;
    slot.seq.store(seq + 1, std::memory_order_release);
    h_.published.fetch_add(1, std::memory_order_relaxed);
  }

  void overrun() {
    const uint64_t head = h_.write_seq.load(std::memory_order_acquire);
    const uint64_t oldest = head > kSlots / 2 ? head - kSlots / 2 : 0;
    if (oldest > cursor_) {
      counters_.overruns += oldest - cursor_;
      cursor_ = oldest;
    } else {
      ++counters_.overruns;
      ++cursor_;
    }
  }

  // A frame of a slot skipped as a hole that has been published since. Holes older than
  // kHoleGiveUpNs (their sender died) or overwritten by the ring are counted as lost.
  ReceiveStatus lateFrame(ReceivedFrame* out, int64_t now) {
    for (size_t i = 0; i < holes_used_;) {
      const Hole h = holes_[i];
      Slot& slot = ring_->slots[h.index % kSlots];
      const uint64_t seq = slot.seq.load(std::memory_order_acquire);
      bool drop = seq > h.index + 1 || now - h.since > kHoleGiveUpNs, deliver = false;
      ReceivedFrame copy;
      uint32_t sender = 0;
      if (seq == h.index + 1) {
        copy.frame = slot.frame;
        copy.timestamp_ns = slot.timestamp_ns;
        sender = slot.sender;
        std::atomic_thread_fence(std::memory_order_acquire);
        deliver = slot.seq.load(std::memory_order_relaxed) == seq;
        drop = !deliver;
      }
      if (!deliver && !drop) {
        ++i;
        continue;
      }
      holes_[i] = holes_[--holes_used_];
      if (drop) ++counters_.overruns;
      if (deliver && sender != id_) {
        *out = copy;
        ++counters_.received;
        return ReceiveStatus::kFrame;
      }
    }
    return ReceiveStatus::kTimeout;
  }

  // Error frames for the start and end of a bus-off period, once each per endpoint.
  ReceiveStatus busOffTransition(ReceivedFrame* out, int64_t now) {
    const bool off = now < h_.bus_off_until_ns.load(std::memory_order_relaxed);
    if (off == reported_bus_off_) return ReceiveStatus::kTimeout;
    reported_bus_off_ = off;
    *out = ReceivedFrame{};
    out->frame.can_id = CAN_ERR_FLAG | (off ? CAN_ERR_BUSOFF : CAN_ERR_RESTARTED);
    out->frame.len = CAN_ERR_DLC;
    out->timestamp_ns = now;
    ++counters_.error_frames;
    return ReceiveStatus::kErrorFrame;
  }

  static void sleepUntil(int64_t t_ns) {
    timespec ts{time_t(t_ns / 1'000'000'000), long(t_ns % 1'000'000'000)};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
  }

  uint64_t next() {  // xorshift64*
    rng_ ^= rng_ >> 12;
    rng_ ^= rng_ << 25;
    rng_ ^= rng_ >> 27;
    return rng_ * 0x2545F4914F6CDD1Dull;
  }
  bool chance(uint32_t p) { return p > 0 && next() % 1'000'000 < p; }

  std::string name_;
  Ring* ring_;
  Header& h_;
  uint32_t id_ = 0;
  uint64_t cursor_ = 0;
  uint64_t rng_ = 1;
  bool reported_bus_off_ = false;
  TransportCounters counters_;
  struct Hole {
    uint64_t index;
    int64_t since;
  };
  std::array<Hole, 32> holes_{};
  size_t holes_used_ = 0;
  uint64_t hole_cursor_ = 0;  // the slot hole_since_ times
  int64_t hole_since_ = 0;
};

}  // namespace

std::string MockBusFaults::validate() const {
  auto rate = [](const char* field, double v) -> std::string {
    if (!std::isfinite(v) || v < 0 || v > 1)
      return std::string(field) + " must be within [0, 1], got " + std::to_string(v);
    return {};
  };
  for (auto [f, v] : {std::pair{"drop_rate", drop_rate}, std::pair{"corrupt_rate", corrupt_rate},
                      std::pair{"duplicate_rate", duplicate_rate}})
    if (std::string e = rate(f, v); !e.empty()) return e;
  if (!std::isfinite(delay_ms) || delay_ms < 0 || delay_ms > 1000)
    return "delay_ms must be within [0, 1000] ms, got " + std::to_string(delay_ms);
  return {};
}

void validateMockBusName(const std::string& name) {
  bool ok = !name.empty() && name.size() <= 64;
  for (char c : name)
    ok = ok && (std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-');
  if (!ok)
    throw std::invalid_argument("mock bus name '" + name +
                                "' must be 1 to 64 characters of [A-Za-z0-9_-]");
}

std::unique_ptr<CanTransport> openMockBus(const std::string& name) {
  Ring* ring = mapRing(name);
  try {
    return std::make_unique<MockBusEndpoint>(name, ring);
  } catch (...) {
    ::munmap(ring, sizeof(Ring));
    throw;
  }
}

struct MockBusControl::Mapping {
  Ring* ring;
};

MockBusControl::MockBusControl(const std::string& name) : map_(new Mapping{mapRing(name)}) {}
MockBusControl::~MockBusControl() {
  ::munmap(map_->ring, sizeof(Ring));
  delete map_;
}

void MockBusControl::setFaults(const MockBusFaults& f) {
  if (std::string e = f.validate(); !e.empty())
    throw std::invalid_argument("mock bus faults: " + e);
  Header& h = map_->ring->header;
  h.drop_ppm = ppm(f.drop_rate);
  h.corrupt_ppm = ppm(f.corrupt_rate);
  h.duplicate_ppm = ppm(f.duplicate_rate);
  h.delay_us = uint32_t(std::lround(f.delay_ms * 1000));
  wakeAll(h);
}

namespace {
int64_t durationNs(double ms, const char* what) {
  if (!std::isfinite(ms) || ms < 0 || ms > 3.6e6)
    throw std::invalid_argument(std::string("mock bus ") + what +
                                ": duration must be within [0, 3600000] ms, got " +
                                std::to_string(ms));
  return int64_t(ms * 1e6);
}
}  // namespace

void MockBusControl::busOff(double duration_ms) {
  const int64_t d = durationNs(duration_ms, "bus-off");
  Header& h = map_->ring->header;
  h.bus_off_until_ns = monotonicNs() + d;
  wakeAll(h);
}

void MockBusControl::partition(double duration_ms) {
  const int64_t d = durationNs(duration_ms, "partition");
  Header& h = map_->ring->header;
  h.partition_until_ns = monotonicNs() + d;
  wakeAll(h);
}

MockBusStats MockBusControl::stats() const {
  const Header& h = map_->ring->header;
  return {h.published.load(),  h.dropped.load(),     h.corrupted.load(),
          h.duplicated.load(), h.partitioned.load(), h.refused_bus_off.load()};
}

void MockBusControl::unlink(const std::string& name) {
  validateMockBusName(name);
  ::unlink(shmPath(name).c_str());
}

}  // namespace ngpmpc::bus
